"""hgloc.synth.writer: every dataset layout it writes prepares to the same shards."""

from __future__ import annotations

import importlib.util
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from torchvision.io import encode_png

from hgloc.data.readers.sevenscenes.layout import parse_pose
from hgloc.data.readers.twelvescenes.layout import parse_info, parse_split
from hgloc.synth import (
    synth_scene,
)
from hgloc.synth.writer import MARKER, Frame, layout_groups

LAYOUT_KW = dict(
    scene="lay",
    train_seqs=(1, 2),
    test_seqs=(3,),
    frames=4,
    seed=5,
    image_size=(48, 64),
    progress=False,
)


_COLMAP = pytest.param(
    "colmap",
    marks=pytest.mark.skipif(
        importlib.util.find_spec("pycolmap") is None, reason="pycolmap not installed"
    ),
)


def _prepared(tmp_path: Path, layout: str) -> dict:
    import h5py

    from hgloc.data.prepare.config import PrepareConfig
    from hgloc.data.prepare.pipeline import prepare

    root = synth_scene(tmp_path / layout, layout=layout, **LAYOUT_KW)
    extra = {"test_list": root / "test_images.txt"} if layout in ("colmap", "poses") else {}
    (manifest,) = prepare(
        PrepareConfig(
            root=root,
            out=tmp_path / f"out-{layout}",
            workers=0,
            image_size=32,
            progress=False,
            **extra,
        )
    )
    out = {"manifest": json.loads(manifest.read_text())}
    for split in ("train", "test"):
        with h5py.File(manifest.parent / f"{split}-00000.h5") as f:
            out[split] = {k: f[k][()] for k in ("images", "q", "t", "seq", "frame")}
    return out


@pytest.fixture(scope="module")
def sevenscenes_shards(tmp_path_factory) -> dict:
    return _prepared(tmp_path_factory.mktemp("layouts"), "7scenes")


def test_prepare_reads_both_synth_layouts_identically(tmp_path):
    import h5py

    from hgloc.data.prepare.config import PrepareConfig
    from hgloc.data.prepare.pipeline import prepare
    from hgloc.geometry import pose_to_matrix

    kw = dict(
        scene="lay",
        train_seqs=(1,),
        test_seqs=(2,),
        frames=4,
        seed=3,
        image_size=(48, 64),
        progress=False,
    )
    synth_scene(tmp_path / "folders", **kw)
    synth_scene(tmp_path / "zips", zipped=True, **kw)
    shards = {}
    for layout in ("folders", "zips"):
        (manifest,) = prepare(
            PrepareConfig(
                root=tmp_path / layout,
                out=tmp_path / f"out-{layout}",
                workers=0,
                image_size=32,
                progress=False,
            )
        )
        with h5py.File(manifest.parent / "test-00000.h5") as f:
            shards[layout] = {k: f[k][()] for k in ("images", "q", "t", "seq", "frame")}
    for key in shards["folders"]:
        np.testing.assert_array_equal(shards["folders"][key], shards["zips"][key])
    # The shard poses are the pose files' matrices.
    T = parse_pose((tmp_path / "folders" / "lay" / "seq-02" / "frame-000001.pose.txt").read_text())
    got = pose_to_matrix(
        torch.from_numpy(shards["folders"]["q"][1]).double(),
        torch.from_numpy(shards["folders"]["t"][1]).double(),
    )
    np.testing.assert_allclose(got.numpy(), T, atol=1e-5)


@pytest.mark.parametrize("layout", ["cambridge", "poses", _COLMAP])
def test_every_layout_prepares_to_the_same_shards(layout, tmp_path, sevenscenes_shards):
    ref, got = sevenscenes_shards, _prepared(tmp_path, layout)
    assert got["manifest"]["dataset"] == layout
    for split in ("train", "test"):
        a, b = ref[split], got[split]
        np.testing.assert_array_equal(a["images"], b["images"])
        np.testing.assert_array_equal(a["seq"], b["seq"])
        np.testing.assert_array_equal(a["frame"], b["frame"])
        np.testing.assert_allclose(b["t"], a["t"], atol=1e-6)
        dots = np.abs((a["q"].astype(np.float64) * b["q"]).sum(axis=1))  # q up to sign
        np.testing.assert_allclose(dots, 1.0, atol=1e-6)
        np.testing.assert_allclose(np.abs(b["q"]), np.abs(a["q"]), atol=1e-6)
    for key in ("image_size", "mean", "std", "default_beta"):
        assert got["manifest"][key] == ref["manifest"][key], key
    assert got["manifest"]["splits"]["test"]["names"] == [
        f"seq3/frame{i:05d}.png" for i in range(4)
    ]
    assert got["manifest"]["units"] == ("model units" if layout == "colmap" else "m")


def test_cambridge_and_pose_list_layouts(tmp_path):
    root = synth_scene(tmp_path / "c", layout="cambridge", **{**LAYOUT_KW, "frames": 2})
    names = sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file())
    assert names == [MARKER, "dataset_test.txt", "dataset_train.txt"] + [
        f"seq{s}/frame{i:05d}.png" for s in (1, 2, 3) for i in range(2)
    ]
    lines = (root / "dataset_train.txt").read_text().splitlines()
    assert lines[:3] == [
        "Visual Landmark Dataset V1",
        "ImageFile, Camera Position [X Y Z W P Q R]",
        "",
    ]
    assert len(lines) == 3 + 4 and lines[3].startswith("seq1/frame00000.png ")
    archive = synth_scene(
        tmp_path / "z", layout="cambridge", zipped=True, **{**LAYOUT_KW, "frames": 2}
    )
    with zipfile.ZipFile(archive) as z:
        members = sorted(n for n in z.namelist() if not n.endswith("/"))
    assert members == sorted(f"lay/{n}" for n in names if n != MARKER)  # the archive's comment
    for name in names[1:]:
        with zipfile.ZipFile(archive) as z:
            assert z.read(f"lay/{name}") == (root / name).read_bytes()
    poses = synth_scene(tmp_path / "p", layout="poses", **{**LAYOUT_KW, "frames": 2})
    assert (poses / "test_images.txt").read_text() == "seq3/frame00000.png\nseq3/frame00001.png\n"
    assert (poses / "images" / "seq1" / "frame00001.png").read_bytes() == (
        root / "seq1" / "frame00001.png"
    ).read_bytes()
    with pytest.raises(ValueError, match="zipped applies to the 7scenes and cambridge layouts"):
        synth_scene(tmp_path / "x", layout="poses", zipped=True, **LAYOUT_KW)
    with pytest.raises(ValueError, match="unknown layout"):
        synth_scene(tmp_path / "x", layout="kitti", **LAYOUT_KW)


def _png(value: int) -> bytes:
    return encode_png(torch.full((3, 6, 8), value, dtype=torch.uint8)).numpy().tobytes()


def test_twelvescenes_layout_numbers_frames_test_first_with_one_inf_pose():
    def frames(seq):
        for i in range(2):
            yield Frame(seq, i, np.diag([1.0, 1, 1, 1]) + np.eye(4, k=3) * seq, _png(seq), b"D")

    K = np.array([[10.0, 0, 4], [0, 10.0, 3], [0, 0, 1]])
    groups = layout_groups(
        "12scenes",
        {"train": [1, 2], "test": [3]},
        frames,
        K=K,
        image_size=(6, 8),
        prefix="kitchen/",
    )
    files = {rel: data for _, entries in groups for rel, data in entries}
    assert sorted(files)[:3] == [
        "kitchen/data/frame-000000.color.jpg",
        "kitchen/data/frame-000000.depth.png",
        "kitchen/data/frame-000000.pose.txt",
    ]
    assert (
        len(files) == 6 * 3 + 2 and files["kitchen/data/frame-000000.color.jpg"][:2] == b"\xff\xd8"
    )
    assert parse_split(files["kitchen/split.txt"].decode()) == (0, 2)
    assert parse_info(files["kitchen/info.txt"].decode())["color"]["fx"] == 10.0
    poses = {n: files[f"kitchen/data/frame-{n:06d}.pose.txt"].decode() for n in range(6)}
    assert [n for n, text in poses.items() if "INF" in text] == [2]  # the first training frame
    assert parse_pose(poses[0])[0, 3] == 3.0 and parse_pose(poses[3])[0, 3] == 1.0


def test_twelvescenes_scene_names_a_room(tmp_path):
    with pytest.raises(ValueError, match="12scenes layout names a room <apt>-<room>"):
        synth_scene(tmp_path, scene="room", layout="12scenes", frames=1, progress=False)
