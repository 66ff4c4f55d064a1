"""prepare --depth: depth in the colour camera at the shard size, and its intrinsics."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import torch

from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.depth import scale_intrinsics
from hgloc.data.prepare.pipeline import prepare
from hgloc.data.readers.sevenscenes.layout import (
    COLOR_FROM_DEPTH,
    COLOR_INTRINSICS,
    DEPTH_INTRINSICS,
)
from hgloc.geometry import pose_to_matrix
from hgloc.synth import synth_scene
from hgloc.synth.render import INVALID_DEPTH, render_frames
from hgloc.synth.trajectories import trajectory
from hgloc.synth.writer import Frame, layout_groups, write_tree
from tests.data.scene_tree import png_bytes

OPTS = {"workers": 0, "progress": False, "depth": True}


def _shard(out, scene):
    manifest = json.loads((out / scene / "manifest.json").read_text())
    with h5py.File(out / scene / "train-00000.h5") as f:
        return manifest, f["depth"][()], f["q"][()], f["t"][()]


def _agreement(stored: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    """(share of the truth's valid pixels the stored depth has, share of the stored valid
    pixels the truth lacks, share of the pixels valid in both whose depths differ by more
    than 2% + 2 mm)."""
    truth = np.where(truth == INVALID_DEPTH, 0, truth).astype(np.float64)
    stored = stored.astype(np.float64)
    both = (stored > 0) & (truth > 0)
    far = (np.abs(stored - truth) > 0.02 * truth + 2)[both].mean()
    return float(both.sum() / (truth > 0).sum()), float((truth == 0)[stored > 0].mean()), float(far)


def _k(manifest) -> dict:
    return manifest["depth"]["intrinsics"]


def test_synthetic_depth_is_the_renderers_at_shard_size(tmp_path):
    # 64x96 renders stored at 32x48: the renderer's camera (Kinect 585 scaled) for both.
    synth_scene(tmp_path / "raw", scene="room", train_seqs=(1,), test_seqs=(2,), frames=3,
                image_size=(64, 96), progress=False)  # fmt: skip
    prepare(PrepareConfig(root=tmp_path / "raw", out=tmp_path / "out", image_size=32,
                          depth_camera="synth", **OPTS))  # fmt: skip
    manifest, depth, q, t = _shard(tmp_path / "out", "room")
    block = manifest["depth"]
    assert block["registered"] is True and block["camera"] == "synth"
    assert block["image_size"] == manifest["image_size"] == [32, 48]
    assert block["label_from_color"] == np.eye(4).tolist()
    k = {"fx": 585 * 96 / 640, "fy": 585 * 64 / 480, "cx": 320 * 96 / 640, "cy": 240 * 64 / 480}
    assert _k(manifest) == pytest.approx(scale_intrinsics(k, (64, 96), (32, 48)))
    assert depth.dtype == np.uint16 and depth.shape == (3, 32, 48)
    poses = pose_to_matrix(torch.from_numpy(q).double(), torch.from_numpy(t).double())
    _, truth = render_frames(poses, (32, 48), _k(manifest))
    # Min-pooled 2x2 blocks against rays through the block centres: equal on surfaces, the
    # nearer side at depth edges. Tolerance: 2% + 2 mm on >= 95% of the pixels, and the
    # valid masks agree on >= 98%.
    covered, spurious, far = _agreement(depth, truth.numpy())
    assert covered >= 0.98 and spurious <= 0.02 and far <= 0.05, (covered, spurious, far)


def _kinect_scene(root, size=(120, 160), frames=3) -> np.ndarray:
    """A 7-Scenes-layout scene ``chess``: colour from the colour camera, depth from the Kinect
    depth camera (its own intrinsics and the depth -> RGB offset), depth-camera pose files."""
    world_from_color = trajectory(1, frames=frames, seed=3)
    color_from_depth = torch.tensor(COLOR_FROM_DEPTH, dtype=torch.float64)
    world_from_depth = world_from_color @ color_from_depth
    k_color = scale_intrinsics(COLOR_INTRINSICS, (480, 640), size)
    k_depth = scale_intrinsics(DEPTH_INTRINSICS, (480, 640), size)
    rgb, _ = render_frames(world_from_color, size, k_color)
    _, depth = render_frames(world_from_depth, size, k_depth)
    made = {seq: [Frame(seq, i, world_from_depth[i].numpy(),
                        png_bytes(rgb[i].permute(1, 2, 0).numpy()), png_bytes(depth[i].numpy()))
                  for i in range(frames)] for seq in (1, 2)}  # fmt: skip
    groups = layout_groups("7scenes", {"train": [1], "test": [2]}, lambda s: made[s])
    write_tree(root / "chess", groups)
    return world_from_color.numpy(), depth.numpy()


def test_kinect_depth_is_registered_to_the_colour_camera(tmp_path):
    world_from_color, raw = _kinect_scene(tmp_path / "raw")
    prepare(PrepareConfig(root=tmp_path / "raw", out=tmp_path / "out", image_size=60, **OPTS))
    manifest, depth, _, _ = _shard(tmp_path / "out", "chess")
    block = manifest["depth"]
    assert block["camera"] == "kinect" and block["image_size"] == [60, 80]
    np.testing.assert_allclose(block["label_from_color"], np.linalg.inv(COLOR_FROM_DEPTH))
    assert _k(manifest) == pytest.approx(scale_intrinsics(COLOR_INTRINSICS, (480, 640), (60, 80)))
    _, truth = render_frames(torch.from_numpy(world_from_color), (60, 80), _k(manifest))
    # The colour camera (fx 525) sees more than the depth camera (585): its border has no
    # depth, ~1 - (525/585)^2 of the image. Where both have depth they agree within 2% + 2 mm
    # on >= 95% of the pixels.
    covered, spurious, far = _agreement(depth, truth.numpy())
    assert covered >= 0.75 and spurious <= 0.02 and far <= 0.05, (covered, spurious, far)
    # The raw depth taken as the colour camera's (hgloc 0.1's nearest rescale) is far worse.
    naive = raw[:, ::2, ::2]
    assert _agreement(naive, truth.numpy())[2] > 4 * far + 0.05


def test_depth_camera_needs_depth(tmp_path):
    with pytest.raises(ValueError, match="--depth-camera applies with --depth"):
        prepare(PrepareConfig(root=tmp_path, out=tmp_path / "out", depth_camera="synth",
                              workers=0, progress=False))  # fmt: skip
