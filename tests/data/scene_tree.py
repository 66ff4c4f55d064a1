"""Builders of small 7-Scenes trees, in both layouts (folders and official zips)."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation

from hgloc.data.sevenscenes import (
    SPLIT_FILES,
    format_pose,
    format_split,
    frame_stem,
    sequence_dirname,
)

#: sequence -> frame numbers; seq 2 does not start at 0.
FRAMES = {1: [0, 1, 2, 3], 2: [5, 6, 7], 3: [0, 1, 2]}
SPLITS = {"train": [1, 2], "test": [3]}
SIZE = (60, 80)  # H, W of the source images


def png_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def random_pose(rng: np.random.Generator) -> np.ndarray:
    """A world_from_cam matrix whose rotation is off orthonormal by ~2e-4, as real files are."""
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    T[:3, :3] += rng.normal(scale=2e-4, size=(3, 3))
    T[:3, 3] = rng.uniform(-2, 2, size=3)
    return T


def scene_files(seed: int = 0, size=SIZE, frames=FRAMES, splits=SPLITS) -> tuple[dict, dict]:
    """Return ``({relative path: bytes}, {(seq, frame): pose matrix})`` of one scene."""
    rng = np.random.default_rng(seed)
    files, poses = {}, {}
    for split, seqs in splits.items():
        files[SPLIT_FILES[split]] = format_split(seqs).encode()
    for seq, nums in frames.items():
        for frame in nums:
            stem = f"{sequence_dirname(seq)}/{frame_stem(frame)}"
            color = rng.integers(0, 256, size=(*size, 3), dtype=np.uint8)
            depth = rng.integers(500, 4000, size=size).astype(np.uint16)
            depth[0, :5] = 0
            depth[1, :5] = 65535
            T = random_pose(rng)
            files[f"{stem}.color.png"] = png_bytes(color)
            files[f"{stem}.depth.png"] = png_bytes(depth)
            files[f"{stem}.pose.txt"] = format_pose(T).encode()
            poses[seq, frame] = T
    return files, poses


def write_folder(root: Path, name: str, files: dict) -> Path:
    for rel, data in files.items():
        p = root / name / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(data)
    return root / name


def write_zip(root: Path, name: str, files: dict, deflate_seqs=(3,)) -> Path:
    """Write the official layout: name.zip holding name/*Split.txt and name/seq-XX.zip."""
    seqs: dict[str, dict] = {}
    top = {}
    for rel, data in files.items():
        if "/" in rel:
            sdir = rel.split("/")[0]
            seqs.setdefault(sdir, {})[rel] = data
        else:
            top[rel] = data
    root.mkdir(parents=True, exist_ok=True)
    path = root / f"{name}.zip"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as outer:
        for rel, data in top.items():
            outer.writestr(f"{name}/{rel}", data)
        for sdir, members in sorted(seqs.items()):
            buf = io.BytesIO()
            with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as inner:
                for rel, data in sorted(members.items()):
                    inner.writestr(rel, data)
            seq = int(sdir.split("-")[1])
            method = zipfile.ZIP_DEFLATED if seq in deflate_seqs else zipfile.ZIP_STORED
            outer.writestr(
                zipfile.ZipInfo(f"{name}/{sdir}.zip"), buf.getvalue(), compress_type=method
            )
    return path
