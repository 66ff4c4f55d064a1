"""Tests of hgloc.synth: the 7-Scenes layout, depth/pose consistency, determinism, archives, and
the same scene in every layout preparing to the same shards."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from torchvision.io import ImageReadMode, decode_png

from hgloc.cli.main import main
from hgloc.core.errors import HglocError
from hgloc.data.readers.sevenscenes.layout import format_pose, parse_pose, parse_split
from hgloc.synth import (
    INVALID_DEPTH,
    ROOM_BOUNDS,
    intrinsics_matrix,
    render_frames,
    synth_scene,
)
from hgloc.synth.writer import MARKER, ZIP_COMMENT

SMALL = (120, 160)  # a quarter of 640 x 480: the geometry tests need no more


FRAMES = 24  # per sequence: one loop round the room, 15 degrees apart


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _frame_names(frames: int) -> set[str]:
    kinds = ("color.png", "depth.png", "pose.txt")
    return {f"frame-{i:06d}.{kind}" for i in range(frames) for kind in kinds}


def _small(out, **kwargs) -> Path:
    """The small two-sequence scene (seq-01 train, seq-02 test) under ``out``."""
    base = {"train_seqs": (1,), "test_seqs": (2,), "frames": FRAMES, "image_size": SMALL}
    return synth_scene(out, progress=False, **{**base, **kwargs})


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory) -> Path:
    return _small(tmp_path_factory.mktemp("synth"))


def test_full_resolution_layout_and_formats(tmp_path):
    root = synth_scene(
        tmp_path, scene="room", train_seqs=(1, 3), test_seqs=(2,), frames=2, progress=False
    )
    assert root == tmp_path / "room"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["room"]  # no temporary left behind
    assert (root / "TrainSplit.txt").read_bytes() == b"sequence1\r\nsequence3\r\n"
    assert parse_split((root / "TestSplit.txt").read_text()) == [2]
    assert sorted(p.name for p in root.iterdir()) == [
        MARKER,
        "TestSplit.txt",
        "TrainSplit.txt",
        "seq-01",
        "seq-02",
        "seq-03",
    ]
    for seq_dir in sorted(root.glob("seq-*")):
        assert {p.name for p in seq_dir.iterdir()} == _frame_names(2)
        for i in range(2):
            stem = seq_dir / f"frame-{i:06d}"
            with Image.open(f"{stem}.color.png") as im:
                assert (im.format, im.mode, im.size) == ("PNG", "RGB", (640, 480))
            with Image.open(f"{stem}.depth.png") as im:
                assert (im.format, im.mode, im.size) == ("PNG", "I;16", (640, 480))
                depth_pil = np.array(im)
            data = torch.frombuffer(
                bytearray(Path(f"{stem}.depth.png").read_bytes()), dtype=torch.uint8
            )
            depth = decode_png(data, ImageReadMode.UNCHANGED)
            assert depth.dtype == torch.uint16 and depth.shape == (1, 480, 640)
            valid = depth_pil[depth_pil != INVALID_DEPTH]
            assert np.array_equal(depth[0].numpy().astype(np.int64), depth_pil.astype(np.int64))
            # Millimetres of a room at most 5.7 m across, read back identically by both.
            assert valid.size > 0.9 * depth_pil.size and 400 <= valid.min() and valid.max() <= 4000
            text = Path(f"{stem}.pose.txt").read_bytes().decode("ascii")
            assert text.count("\r\n") == 4
            T = parse_pose(text)
            assert text == format_pose(T)
            R = T[:3, :3]
            np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-6)
            assert abs(np.linalg.det(R) - 1) < 1e-6
            np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
            # Camera-to-world: the translation is the camera centre, inside the room.
            assert (ROOM_BOUNDS[0] < T[:3, 3]).all() and (T[:3, 3] < ROOM_BOUNDS[1]).all()


def test_same_seed_same_bytes_other_seed_differs(tmp_path, small_scene):
    again = _small(tmp_path / "a")
    assert _tree(again) == _tree(small_scene)
    other = _small(tmp_path / "b", seed=1)
    first, second = _tree(small_scene), _tree(other)
    assert first.keys() == second.keys()
    for name in first:
        if name.endswith((".pose.txt", ".color.png")):
            assert first[name] != second[name], name


def test_zipped_layout_matches_folders(tmp_path, small_scene):
    archive = _small(tmp_path, zipped=True)
    assert archive == tmp_path / "synthroom.zip"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["synthroom.zip"]
    folder = _tree(small_scene)
    with zipfile.ZipFile(archive) as outer:
        assert outer.testzip() is None
        names = [n for n in outer.namelist() if not n.endswith("/")]
        assert sorted(names) == [
            "synthroom/TestSplit.txt",
            "synthroom/TrainSplit.txt",
            "synthroom/seq-01.zip",
            "synthroom/seq-02.zip",
        ]
        assert outer.read("synthroom/TrainSplit.txt") == folder["TrainSplit.txt"]
        assert outer.read("synthroom/TestSplit.txt") == folder["TestSplit.txt"]
        for seq in ("seq-01", "seq-02"):
            with zipfile.ZipFile(io.BytesIO(outer.read(f"synthroom/{seq}.zip"))) as inner:
                members = [n for n in inner.namelist() if not n.endswith("/")]
                assert sorted(members) == sorted(f"{seq}/{n}" for n in _frame_names(FRAMES))
                for name in members:
                    assert inner.read(name) == folder[name], name
    again = _small(tmp_path / "again", zipped=True)
    assert again.read_bytes() == archive.read_bytes()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"train_seqs": (1, 2), "test_seqs": (2,)}, "overlap"),
        ({"frames": 0}, "frames"),
        ({"frames": 2.5}, "frames"),
        ({"train_seqs": ()}, "at least one"),
        ({"test_seqs": (3, 3)}, "twice"),
        ({"test_seqs": (0,)}, "positive"),
        ({"scene": "a/b"}, "scene"),
        ({"image_size": (0, 64)}, "image_size"),
    ],
)
def test_argument_errors(tmp_path, kwargs, message):
    with pytest.raises(ValueError, match=message):
        synth_scene(tmp_path, progress=False, **kwargs)
    assert not any(tmp_path.iterdir())


def test_existing_output_needs_overwrite(tmp_path):
    args = {
        "train_seqs": (1,),
        "test_seqs": (2,),
        "frames": 1,
        "image_size": (24, 32),
        "progress": False,
    }
    root = synth_scene(tmp_path, **args)
    with pytest.raises(FileExistsError, match="overwrite"):
        synth_scene(tmp_path, **args)
    assert synth_scene(tmp_path, overwrite=True, **args) == root
    assert sorted(p.name for p in tmp_path.iterdir()) == ["synthroom"]
    # A file synth did not write is never deleted: --overwrite refuses, naming it.
    (root / "stale.txt").write_text("x")
    with pytest.raises(HglocError, match="holds stale.txt, which hgloc synth did not write"):
        synth_scene(tmp_path, overwrite=True, **args)
    assert (root / "stale.txt").read_text() == "x"


def test_overwrite_refuses_a_real_scene(tmp_path, capsys):
    """`hgloc synth DATA --scene redkitchen --overwrite` never deletes a real scene."""
    real = tmp_path / "redkitchen"
    (real / "seq-01").mkdir(parents=True)
    (real / "seq-01" / "frame-000000.color.png").write_bytes(b"real")
    (real / "TrainSplit.txt").write_text("sequence1\n")
    before = {p: p.read_bytes() for p in real.rglob("*") if p.is_file()}
    argv = ["synth", str(tmp_path), "--scene", "redkitchen", "--overwrite", "--frames", "1"]
    assert main(argv) == 1
    assert f"{real}: has no {MARKER} marker" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in real.rglob("*") if p.is_file()} == before
    real_zip = tmp_path / "office.zip"
    real_zip.write_bytes(b"PK not synth")
    with pytest.raises(HglocError, match="not an archive hgloc synth wrote"):
        synth_scene(
            tmp_path,
            scene="office",
            zipped=True,
            overwrite=True,
            frames=1,
            image_size=(24, 32),
            progress=False,
        )
    assert real_zip.read_bytes() == b"PK not synth"


def test_synth_marks_its_scenes_and_replaces_them(tmp_path):
    args = {
        "frames": 1,
        "image_size": (24, 32),
        "progress": False,
        "train_seqs": (1,),
        "test_seqs": (2,),
    }
    root = synth_scene(tmp_path, **args)
    listed = json.loads((root / MARKER).read_text())["files"]
    assert sorted(listed) == sorted(
        p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file() and p.name != MARKER
    )
    archive = synth_scene(tmp_path, zipped=True, **args)
    assert zipfile.ZipFile(archive).comment == ZIP_COMMENT
    assert synth_scene(tmp_path, zipped=True, overwrite=True, **args) == archive


def test_intrinsics_default_to_the_kinect_scaled():
    K = intrinsics_matrix((480, 640))
    np.testing.assert_array_equal(K.numpy(), [[585, 0, 320], [0, 585, 240], [0, 0, 1]])
    np.testing.assert_allclose(
        intrinsics_matrix(SMALL).numpy()[:2], [[146.25, 0, 80], [0, 146.25, 60]]
    )
    K2 = intrinsics_matrix((10, 10), {"fx": 1.0, "fy": 2.0, "cx": 3.0, "cy": 4.0})
    np.testing.assert_array_equal(K2.numpy(), [[1, 0, 3], [0, 2, 4], [0, 0, 1]])
    with pytest.raises(ValueError, match="intrinsics"):
        intrinsics_matrix((10, 10), np.eye(4))
    with pytest.raises(ValueError, match="world_from_cam"):
        render_frames(torch.eye(3))
