"""Tests of hgloc.synth.paths and ``hgloc synth --trajectory``: recorded camera paths read
from every pose-file form, the room fitted around them, and scenes rendered along them."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from PIL import Image

from hgloc.cli.main import main
from hgloc.core.errors import DataError
from hgloc.data.readers.pgt import format_pgt_line
from hgloc.data.readers.posefile import write_poses
from hgloc.data.readers.sevenscenes.layout import parse_pose, parse_split
from hgloc.geometry import matrix_to_pose
from hgloc.synth import synth_scene, trajectory
from hgloc.synth.paths import (
    CAMERA_CLEARANCE_M,
    WALL_MARGIN_M,
    fit_room,
    path_convention,
    read_path,
)

SMALL = (30, 40)


def _world_from_room() -> torch.Tensor:
    """A rigid transform that tilts the room's z-up world into a 7-Scenes-like y-down one."""
    a = math.radians(100.0)
    R = torch.tensor(
        [
            [1.0, 0, 0],
            [0, math.cos(a), -math.sin(a)],
            [0, math.sin(a), math.cos(a)],
        ],
        dtype=torch.float64,
    )
    b = math.radians(35.0)
    Rz = torch.tensor(
        [
            [math.cos(b), -math.sin(b), 0],
            [math.sin(b), math.cos(b), 0],
            [0, 0, 1.0],
        ],
        dtype=torch.float64,
    )
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3], T[:3, 3] = R @ Rz, torch.tensor([0.4, -2.0, 1.5], dtype=torch.float64)
    return T


def _recorded(seqs, frames=12) -> dict[int, torch.Tensor]:
    """Poses of the synthetic loops, moved into another world frame (as a recording's)."""
    W = _world_from_room()
    return {s: W @ trajectory(s, frames, seed=3) for s in seqs}


def _write_pgt(path, poses: dict[int, torch.Tensor], step: int = 1) -> None:
    lines = []
    for seq, T in poses.items():
        q, t = matrix_to_pose(T)
        lines += [format_pgt_line(seq, i * step, q[i], t[i], 525.0) for i in range(len(T))]
    path.write_text("".join(reversed(lines)))  # in no particular order, like the pGT files


def _write_list(path, poses: dict[int, torch.Tensor], convention="cam_to_world") -> None:
    records = []
    for seq, T in poses.items():
        q, t = matrix_to_pose(T)
        records += [
            {"image": f"seq-{seq:02d}/frame-{i:06d}.color.png", "q": q[i], "t": t[i]}
            for i in range(len(T))
        ]
    write_poses(path, records, convention=convention)


def test_pgt_file_round_trips_to_its_poses(tmp_path):
    poses = _recorded((1, 4))
    _write_pgt(tmp_path / "train.txt", poses, step=10)
    paths = read_path(tmp_path / "train.txt")
    assert sorted(paths) == [1, 4]
    for seq, T in poses.items():
        assert paths[seq].frames == tuple(range(0, 120, 10))
        assert torch.allclose(paths[seq].world_from_cam, T, atol=1e-6)
    sub = read_path(tmp_path / "train.txt", every=5)
    assert sub[1].frames == (0, 50, 100)
    assert torch.allclose(sub[1].world_from_cam, poses[1][[0, 5, 10]], atol=1e-6)


@pytest.mark.parametrize("convention", ["cam_to_world", "world_to_cam"])
def test_pose_lists_in_both_conventions(tmp_path, convention):
    poses = _recorded((2,))
    _write_list(tmp_path / "p.txt", poses, convention)
    given = "auto" if convention == "cam_to_world" else convention
    path = read_path(tmp_path / "p.txt", convention=given)[2]
    assert torch.allclose(path.world_from_cam, poses[2], atol=1e-6)
    if convention == "world_to_cam":  # read as camera-to-world it is a different path
        wrong = read_path(tmp_path / "p.txt")[2].world_from_cam
        assert not torch.allclose(wrong, poses[2], atol=1e-3)


def test_cambridge_names_and_bad_names(tmp_path):
    q, t = matrix_to_pose(_recorded((1,), 2)[1])
    write_poses(
        tmp_path / "c.txt",
        [{"image": f"seq3/frame{i + 1:05d}.png", "q": q[i], "t": t[i]} for i in range(2)],
    )
    assert read_path(tmp_path / "c.txt")[3].frames == (1, 2)
    write_poses(tmp_path / "bad.txt", [{"image": "images/img_1.png", "q": q[0], "t": t[0]}])
    with pytest.raises(DataError, match=r"bad\.txt: image 'images/img_1.png' does not name"):
        read_path(tmp_path / "bad.txt")
    write_poses(
        tmp_path / "dup.txt",
        [
            {"image": "seq-1/frame-7.png", "q": q[0], "t": t[0]},
            {"image": "seq-01/frame-000007.color.png", "q": q[1], "t": t[1]},
        ],
    )
    with pytest.raises(DataError, match="same frame 7 of sequence 1"):
        read_path(tmp_path / "dup.txt")
    with pytest.raises(DataError, match="no such trajectory"):
        read_path(tmp_path / "missing.txt")
    with pytest.raises(ValueError, match="every"):
        read_path(tmp_path / "c.txt", every=0)


def test_fitted_room_holds_every_camera_upright():
    poses = torch.cat(list(_recorded((1, 2, 3), 30).values()))
    room_from_world, room = fit_room(poses)
    R = room_from_world[:3, :3]
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=torch.float64), atol=1e-9)
    assert torch.det(R) > 0
    # The recording's up (the synthetic world's z, moved by _world_from_room) is the room's z.
    up = _world_from_room()[:3, :3] @ torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    assert float(R[2] @ up) > math.cos(math.radians(3))
    centres = (room_from_world @ poses)[:, :3, 3].numpy()
    lo, hi = np.asarray(room.bounds[0]), np.asarray(room.bounds[1])
    assert (centres[:, :2] >= lo[:2] + WALL_MARGIN_M - 1e-9).all()
    assert (centres[:, :2] <= hi[:2] - WALL_MARGIN_M + 1e-9).all()
    assert (centres[:, 2] >= 0.4 - 1e-9).all() and (centres[:, 2] <= hi[2] - 0.4 + 1e-9).all()
    for box_lo, box_hi in room.boxes:  # no camera inside or next to a kept box
        gap = np.maximum(np.asarray(box_lo) - centres, 0) + np.maximum(centres - box_hi, 0)
        assert np.linalg.norm(gap, axis=1).min() > CAMERA_CLEARANCE_M


def test_far_apart_cameras_get_a_bigger_room():
    poses = _recorded((1,), 8)[1].clone()
    poses[:, :3, 3] *= 3.0  # a recording three times as wide as the default loops
    _, room = fit_room(poses)
    size = np.subtract(room.bounds[1], room.bounds[0])
    assert size[0] > 6.0 and size[2] >= 2.6


def test_synth_along_recorded_paths_writes_their_poses_and_names(tmp_path):
    train, test = _recorded((1, 2), 6), _recorded((5,), 6)
    _write_pgt(tmp_path / "train.txt", train, step=10)
    _write_list(tmp_path / "test.txt", test)
    args = [
        "synth",
        str(tmp_path / "out"),
        "--scene",
        "rec",
        "--trajectory",
        str(tmp_path / "train.txt"),
        "--test-trajectory",
        str(tmp_path / "test.txt"),
        "--every",
        "2",
        "--progress",
        "off",
    ]
    # auto reads the pGT list as world-to-camera and the pose list as camera-to-world: said.
    with pytest.warns(
        UserWarning,
        match=r"auto reads .*train.txt as world_to_cam and .*test.txt "
        "as cam_to_world",
    ):
        assert main(args) == 0
    scene = tmp_path / "out" / "rec"
    assert parse_split((scene / "TrainSplit.txt").read_text()) == [1, 2]
    assert parse_split((scene / "TestSplit.txt").read_text()) == [5]
    names = sorted(p.name for p in (scene / "seq-01").glob("*.pose.txt"))
    assert names == ["frame-000000.pose.txt", "frame-000020.pose.txt", "frame-000040.pose.txt"]
    got = parse_pose((scene / "seq-01" / "frame-000020.pose.txt").read_text())
    assert np.allclose(got, train[1][2].numpy(), atol=1e-6)  # the recording's world frame
    got = parse_pose((scene / "seq-05" / "frame-000004.pose.txt").read_text())
    assert np.allclose(got, test[5][4].numpy(), atol=1e-6)
    # A scene folder is a trajectory too: its TrainSplit and TestSplit sequences.
    again = synth_scene(
        tmp_path / "again",
        scene="rec",
        trajectory=scene,
        every=1,
        image_size=(480, 640),
        progress=False,
    )
    assert sorted(p.name for p in (again / "seq-05").glob("*.pose.txt")) == sorted(
        p.name for p in (scene / "seq-05").glob("*.pose.txt")
    )
    # The poses went through the files' 6 decimals, so the fitted room moved by ~1e-6 m:
    # the same image up to a few pixels on edges.
    a, b = (
        np.asarray(Image.open(d / "seq-01" / "frame-000020.color.png"), dtype=float)
        for d in (again, scene)
    )
    assert np.abs(a - b).mean() < 0.5


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        ({"frames": 5}, ValueError, "do not apply with trajectory"),
        ({"train_seqs": (7,)}, ValueError, "do not apply with trajectory"),
        ({"test_trajectory": None}, ValueError, "is a pose file"),
        ({"test_trajectory": "same"}, DataError, r"both hold sequence\(s\) \[1\]"),
    ],
)
def test_trajectory_option_errors(tmp_path, kwargs, error, message):
    _write_pgt(tmp_path / "train.txt", _recorded((1,), 3))
    kwargs = {"test_trajectory": tmp_path / "train.txt", **kwargs}
    if kwargs["test_trajectory"] == "same":
        kwargs["test_trajectory"] = tmp_path / "train.txt"
    with pytest.raises(error, match=message):
        synth_scene(
            tmp_path / "out",
            trajectory=tmp_path / "train.txt",
            image_size=SMALL,
            progress=False,
            **kwargs,
        )
    assert not (tmp_path / "out" / "synthroom").exists()


def test_every_without_trajectory_is_refused(tmp_path):
    with pytest.raises(ValueError, match="only with trajectory"):
        synth_scene(tmp_path, every=2, image_size=SMALL, progress=False)


def _line(path, seq: int, xs, q=(1.0, 0.0, 0.0, 0.0)) -> None:
    """A camera-to-world pose list of cameras at ``(x, 0, 0)``, all with orientation ``q``."""
    records = [
        {
            "image": f"seq-{seq:02d}/frame-{i:06d}.color.png",
            "q": torch.tensor(q),
            "t": torch.tensor([float(x), 0.0, 0.0]),
        }
        for i, x in enumerate(xs)
    ]
    write_poses(path, records, convention="cam_to_world")


@pytest.mark.parametrize("metres", [20.0, 5000.0])
def test_cameras_far_apart_render_in_a_room_sized_to_the_path(tmp_path, metres):
    # 20 m raised RuntimeError (a face wider than the 2048-texel atlas), 5 km allocated
    # 6.7 GB and crashed.
    _line(tmp_path / "train.txt", 1, [0.0, metres])
    _line(tmp_path / "test.txt", 2, [metres / 2])
    scene = synth_scene(
        tmp_path / "out",
        trajectory=tmp_path / "train.txt",
        test_trajectory=tmp_path / "test.txt",
        image_size=SMALL,
        progress=False,
    )
    got = parse_pose((scene / "seq-01" / "frame-000001.pose.txt").read_text())
    assert np.allclose(got[:3, 3], [metres, 0, 0], atol=1e-3)
    image = np.asarray(Image.open(scene / "seq-02" / "frame-000000.color.png"), dtype=float)
    assert image.shape == (*SMALL, 3) and image.std() > 1.0  # a room, not an empty frame


def _rot(axis: int, deg: float) -> torch.Tensor:
    a = math.radians(deg)
    R = torch.eye(3, dtype=torch.float64)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[i, i], R[i, j], R[j, i], R[j, j] = math.cos(a), -math.sin(a), math.sin(a), math.cos(a)
    return R


def test_one_train_and_one_test_camera_get_their_up():
    # Two hand-held cameras (world y down, as 7-Scenes; yaw about y, pitch, roll): 4 deg of
    # yaw apart and 3 deg of roll apart, the common perpendicular of their x axes was 33 deg
    # off the world's up.
    T = torch.eye(4, dtype=torch.float64).repeat(2, 1, 1)
    T[1, :3, 3] = torch.tensor([1.5, 0.0, 0.5], dtype=torch.float64)
    for k, (yaw, pitch, roll) in enumerate([(0.0, 10.0, 2.0), (4.0, 10.0, -1.0)]):
        T[k, :3, :3] = _rot(1, yaw) @ _rot(0, pitch) @ _rot(2, roll)
    up = fit_room(T)[0][2, :3]
    true_up = torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)
    assert math.degrees(math.acos(min(1.0, float(up @ true_up)))) < 5.0  # 3.8 deg (10 deg pitch)


def test_path_convention_under_auto(tmp_path):
    _write_pgt(tmp_path / "pgt.txt", _recorded((1,), 3))
    _write_list(tmp_path / "list.txt", _recorded((2,), 3))
    assert path_convention(tmp_path / "pgt.txt") == "world_to_cam"
    assert path_convention(tmp_path / "list.txt") == "cam_to_world"
    assert path_convention(tmp_path / "pgt.txt", "cam_to_world") == "cam_to_world"
