"""hgloc.synth.render: depth/pose consistency, z-depth, textured frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from hgloc.data.readers.sevenscenes.layout import parse_pose
from hgloc.synth import (
    INVALID_DEPTH,
    intrinsics_matrix,
    render_frames,
    synth_scene,
    trajectory,
)
from tests import helpers

SMALL = (120, 160)  # a quarter of 640 x 480: the geometry tests need no more


FRAMES = 24  # per sequence: one loop round the room, 15 degrees apart


_surface_distance = helpers.surface_distance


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
