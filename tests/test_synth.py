"""Tests of hgloc.synth: the 7-Scenes layout, depth/pose consistency, determinism, archives, and
the same scene in every layout preparing to the same shards."""

from __future__ import annotations

import importlib.util
import io
import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from torchvision.io import ImageReadMode, decode_png

from hgloc.data.readers.sevenscenes.layout import format_pose, parse_pose, parse_split
from hgloc.synth import (
    INVALID_DEPTH,
    OBJECT_BOXES,
    ROOM_BOUNDS,
    intrinsics_matrix,
    render_frames,
    synth_scene,
    trajectory,
)

SMALL = (120, 160)  # a quarter of 640 x 480: the geometry tests need no more
FRAMES = 24  # per sequence: one loop round the room, 15 degrees apart


def _tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _frame_names(frames: int) -> set[str]:
    kinds = ("color.png", "depth.png", "pose.txt")
    return {f"frame-{i:06d}.{kind}" for i in range(frames) for kind in kinds}


def _surface_distance(points: np.ndarray) -> np.ndarray:
    """Return each world point's distance ``(P,)`` to the nearest surface of the scene."""
    lo, hi = ROOM_BOUNDS
    dist = np.minimum(points - lo, hi - points).min(axis=-1)  # to the room's walls
    dist = np.abs(dist)
    for box_lo, box_hi in OBJECT_BOXES:
        q = np.maximum(box_lo - points, points - box_hi)  # box signed distance
        sdf = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)
        dist = np.minimum(dist, np.abs(sdf))
    return dist


def _backproject(depth_mm: np.ndarray, world_from_cam: np.ndarray, K: np.ndarray):
    """Return world points ``(P, 3)`` and pixel ``(v, u)`` of a depth map's valid pixels."""
    v, u = np.nonzero(depth_mm != INVALID_DEPTH)
    z = depth_mm[v, u] / 1000.0
    cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=-1)
    return cam @ world_from_cam[:3, :3].T + world_from_cam[:3, 3], (v, u)


def _small(out, **kwargs) -> Path:
    """The small two-sequence scene (seq-01 train, seq-02 test) under ``out``."""
    base = {"train_seqs": (1,), "test_seqs": (2,), "frames": FRAMES, "image_size": SMALL}
    return synth_scene(out, progress=False, **{**base, **kwargs})


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory) -> Path:
    return _small(tmp_path_factory.mktemp("synth"))


def _read_frame(seq_dir: Path, index: int):
    stem = seq_dir / f"frame-{index:06d}"
    depth = np.array(Image.open(f"{stem}.depth.png"))
    pose = parse_pose(Path(f"{stem}.pose.txt").read_text())
    return depth, pose


def test_full_resolution_layout_and_formats(tmp_path):
    root = synth_scene(
        tmp_path, scene="room", train_seqs=(1, 3), test_seqs=(2,), frames=2, progress=False
    )
    assert root == tmp_path / "room"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["room"]  # no temporary left behind
    assert (root / "TrainSplit.txt").read_bytes() == b"sequence1\r\nsequence3\r\n"
    assert parse_split((root / "TestSplit.txt").read_text()) == [2]
    assert sorted(p.name for p in root.iterdir()) == [
        "TestSplit.txt", "TrainSplit.txt", "seq-01", "seq-02", "seq-03",
    ]  # fmt: skip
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


def test_depth_backprojects_onto_scene_surfaces(small_scene):
    K = intrinsics_matrix(SMALL).numpy()
    for seq_dir in sorted(small_scene.glob("seq-*")):
        for i in range(0, FRAMES, 5):
            depth, pose = _read_frame(seq_dir, i)
            points, _ = _backproject(depth, pose, K)
            # 1 mm depth quantisation moves a point by ~1 mm; a wrong convention by metres.
            dist = _surface_distance(points)
            assert np.quantile(dist, 0.999) < 3e-3, f"{seq_dir.name} frame {i}"


def test_depth_reprojects_consistently_between_frames(small_scene):
    K = intrinsics_matrix(SMALL).numpy()
    seq_dir = small_scene / "seq-01"
    depth0, pose0 = _read_frame(seq_dir, 0)
    depth1, pose1 = _read_frame(seq_dir, 1)
    points, _ = _backproject(depth0, pose0, K)
    cam = (points - pose1[:3, 3]) @ pose1[:3, :3]  # world -> camera 1
    uv = cam @ K.T
    u, v = np.rint(uv[:, 0] / uv[:, 2]).astype(int), np.rint(uv[:, 1] / uv[:, 2]).astype(int)
    inside = (cam[:, 2] > 0) & (u >= 0) & (u < SMALL[1]) & (v >= 0) & (v < SMALL[0])
    assert inside.mean() > 0.5  # consecutive frames overlap
    seen = depth1[v[inside], u[inside]]
    ok = seen != INVALID_DEPTH
    err = seen[ok] / 1000.0 - cam[inside, 2][ok]
    # Frame 1 may see something in front of a point (occlusion, err < 0) but never behind it,
    # up to nearest-pixel rounding (~1.4 cm wide pixels at 2 m) at depth edges.
    assert np.mean(err > 0.03) < 0.02
    visible = err > -0.03
    assert visible.mean() > 0.7
    # A wrong pose convention would move the depth by decimetres, not millimetres.
    assert np.median(np.abs(err[visible])) < 5e-3


def test_depth_is_z_depth_not_ray_length():
    # Camera at 2 m height looking along +x, straight at the x = 2 wall from x = 0.
    R = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # columns: right, down, forward
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [0.0, 0.0, 2.0]
    rgb, depth = render_frames(torch.from_numpy(T), (48, 64))
    assert rgb.shape == (1, 3, 48, 64) and rgb.dtype == torch.uint8
    assert depth.shape == (1, 48, 64) and depth.dtype == torch.uint16
    # The middle of the image sees that wall: constant z-depth, although ray lengths vary.
    assert (depth[0, 14:34, 16:48].int() == 2000).all()


def test_frames_are_textured_and_distinct():
    rgb, _ = render_frames(trajectory(1, 5, seed=0)[[0, 4]], (48, 64))
    img = rgb.float()
    assert img.std(dim=(2, 3)).min() > 20  # no flat frames
    # Less than 5% of pixels equal their right neighbour in every channel: no flat regions.
    flat = (img[..., 1:] == img[..., :-1]).all(dim=1).float().mean()
    assert flat < 0.05
    assert (img[0] - img[1]).abs().mean() > 10


def test_trajectory_is_smooth_and_inside_the_room():
    for seq in (1, 2, 3):
        T = trajectory(seq, 200, seed=5).numpy()
        assert T.shape == (200, 4, 4) and T.dtype == np.float64
        R, c = T[:, :3, :3], T[:, :3, 3]
        np.testing.assert_allclose(
            R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9
        )
        np.testing.assert_allclose(np.linalg.det(R), 1, atol=1e-9)
        assert (np.linalg.norm(np.diff(c, axis=0), axis=-1) < 0.1).all()
        cos = np.einsum("nij,nij->n", R[1:], R[:-1])  # trace of the relative rotation
        assert np.degrees(np.arccos(np.clip((cos - 1) / 2, -1, 1))).max() < 10
        assert np.min([ROOM_BOUNDS[1] - c, c - ROOM_BOUNDS[0]]) > 0.4
        assert _surface_distance(c).min() > 0.3  # clear of the objects too
        to_centre = np.array([0.0, 0.0, 1.0]) - c
        assert (np.einsum("ni,ni->n", R[:, :, 2], to_centre) > 0).all()  # facing inwards
    np.testing.assert_array_equal(trajectory(1, 10, 3), trajectory(1, 10, 3))
    assert not torch.equal(trajectory(1, 10, 3), trajectory(2, 10, 3))
    assert not torch.equal(trajectory(1, 10, 3), trajectory(1, 10, 4))
    assert trajectory(1, 1, 0).shape == (1, 4, 4)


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
            "synthroom/TestSplit.txt", "synthroom/TrainSplit.txt",
            "synthroom/seq-01.zip", "synthroom/seq-02.zip",
        ]  # fmt: skip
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
    (root / "stale.txt").write_text("x")
    assert synth_scene(tmp_path, overwrite=True, **args) == root
    assert not (root / "stale.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["synthroom"]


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


def test_prepare_reads_both_synth_layouts_identically(tmp_path):
    import h5py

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
            tmp_path / layout, tmp_path / f"out-{layout}", workers=0, image_size=32, progress=False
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


# -- every layout ---------------------------------------------------------------------------

LAYOUT_KW = dict(scene="lay", train_seqs=(1, 2), test_seqs=(3,), frames=4, seed=5,
                 image_size=(48, 64), progress=False)  # fmt: skip
_COLMAP = pytest.param(
    "colmap",
    marks=pytest.mark.skipif(
        importlib.util.find_spec("pycolmap") is None, reason="pycolmap not installed"
    ),
)


def _prepared(tmp_path: Path, layout: str) -> dict:
    import h5py

    from hgloc.data.prepare.pipeline import prepare

    root = synth_scene(tmp_path / layout, layout=layout, **LAYOUT_KW)
    extra = {"test_list": root / "test_images.txt"} if layout in ("colmap", "poses") else {}
    (manifest,) = prepare(root, tmp_path / f"out-{layout}", workers=0, image_size=32,
                          progress=False, **extra)  # fmt: skip
    out = {"manifest": json.loads(manifest.read_text())}
    for split in ("train", "test"):
        with h5py.File(manifest.parent / f"{split}-00000.h5") as f:
            out[split] = {k: f[k][()] for k in ("images", "q", "t", "seq", "frame")}
    return out


@pytest.fixture(scope="module")
def sevenscenes_shards(tmp_path_factory) -> dict:
    return _prepared(tmp_path_factory.mktemp("layouts"), "7scenes")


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
    assert names == ["dataset_test.txt", "dataset_train.txt"] + [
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
    assert members == sorted(f"lay/{n}" for n in names)
    for name in names:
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
