"""Builders of small 7-Scenes trees, in both layouts (folders and official zips), written by
the package's scene writer (:mod:`hgloc.synth.writer`) and then :func:`unmark`-ed: they stand
for real downloads (``prepare --depth`` takes the Kinect's depth camera for them)."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import h5py
import numpy as np
from PIL import Image
from scipy.spatial.transform import Rotation

from hgloc.synth.writer import MARKER, Frame, group_files, layout_groups, write_tree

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
    """Return ``({relative path: bytes}, {(seq, frame): pose matrix})`` of one scene.

    The files are those :func:`hgloc.synth.writer.layout_groups` writes for 7-Scenes.
    """
    rng = np.random.default_rng(seed)
    made: dict[int, list[Frame]] = {}
    poses = {}
    for seq, nums in frames.items():
        for frame in nums:
            color = rng.integers(0, 256, size=(*size, 3), dtype=np.uint8)
            depth = rng.integers(500, 4000, size=size).astype(np.uint16)
            depth[0, :5] = 0
            depth[1, :5] = 65535
            T = random_pose(rng)
            made.setdefault(seq, []).append(
                Frame(seq, frame, T, png_bytes(color), png_bytes(depth))
            )
            poses[seq, frame] = T
    groups = layout_groups("7scenes", splits, lambda seq: made.get(seq, []))
    files = {rel: data for _, entries in groups for rel, data in entries}
    return files, poses


def unmark(path: Path) -> Path:
    """Remove what marks a tree :func:`~hgloc.synth.writer.write_tree` wrote as synthetic (a
    folder's :data:`~hgloc.synth.writer.MARKER`, an archive's comment): a real download."""
    if path.is_dir():
        (path / MARKER).unlink()
    else:
        with zipfile.ZipFile(path, "a") as z:
            z.comment = b""
    return path


def write_folder(root: Path, name: str, files: dict) -> Path:
    """Write ``files`` as the extracted folder ``root/name`` (through the package's writer)."""
    return unmark(write_tree(root / name, group_files(files), "folder"))


def write_zip(root: Path, name: str, files: dict, deflate_seqs=(3,)) -> Path:
    """Write the official layout: name.zip holding name/*Split.txt and name/seq-XX.zip."""
    deflate = [f"seq-{s:02d}" for s in deflate_seqs]
    tree = write_tree(root / f"{name}.zip", group_files(files), "nested-zip", deflate=deflate)
    return unmark(tree)


def read_manifest(folder: Path) -> dict:
    """The ``manifest.json`` that ``hgloc prepare`` wrote in a scene's output folder."""
    return json.loads((folder / "manifest.json").read_text())


def read_shard(folder: Path, split: str) -> dict:
    """Every dataset of a split's first shard, as numpy arrays."""
    with h5py.File(folder / f"{split}-00000.h5") as f:
        return {k: f[k][()] for k in f}
