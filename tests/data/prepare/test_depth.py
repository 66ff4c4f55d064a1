"""prepare --depth: depth in the colour camera at the shard size, and its intrinsics."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from hgloc.core.errors import DataError
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.depth import register_to_shard, scale_intrinsics
from hgloc.data.prepare.pipeline import prepare
from hgloc.data.readers.sevenscenes.layout import (
    COLOR_FROM_DEPTH,
    COLOR_INTRINSICS,
    DEPTH_INTRINSICS,
    format_pose,
)
from hgloc.data.readers.twelvescenes.layout import format_split, parse_info
from hgloc.geometry import pose_to_matrix
from hgloc.synth import synth_scene
from hgloc.synth.render import INVALID_DEPTH, render_frames
from hgloc.synth.trajectories import trajectory
from hgloc.synth.writer import MARKER, Frame, group_files, layout_groups, write_tree
from tests.data.scene_tree import png_bytes, unmark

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
    synth_scene(
        tmp_path / "raw",
        scene="room",
        train_seqs=(1,),
        test_seqs=(2,),
        frames=3,
        image_size=(64, 96),
        progress=False,
    )
    prepare(
        PrepareConfig(
            root=tmp_path / "raw", out=tmp_path / "out", image_size=32, depth_camera="synth", **OPTS
        )
    )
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
    made = {
        seq: [
            Frame(
                seq,
                i,
                world_from_depth[i].numpy(),
                png_bytes(rgb[i].permute(1, 2, 0).numpy()),
                png_bytes(depth[i].numpy()),
            )
            for i in range(frames)
        ]
        for seq in (1, 2)
    }
    groups = layout_groups("7scenes", {"train": [1], "test": [2]}, lambda s: made[s])
    unmark(write_tree(root / "chess", groups))  # a real 7-Scenes scene: the Kinect's cameras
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


# -- 12-Scenes: the cameras of info.txt ------------------------------------------------------

#: A 12-Scenes-like room at 1/8 of the real sizes: depth 60x80 (fx = fy = 585 @ 640, scaled),
#: colour 121x162 (1296x968 / 8) with another focal; the same pose (extrinsics identity).
DEPTH_K, DEPTH_SIZE = {"fx": 585 / 8, "fy": 585 / 8, "cx": 39.5, "cy": 29.5}, (60, 80)
COLOR_K, COLOR_SIZE = {"fx": 160.0, "fy": 160.0, "cx": 80.5, "cy": 60.0}, (121, 162)
EYE = " ".join(f"{v:g}" for v in np.eye(4).flatten())


def _intrinsic(k: dict) -> str:
    m = [k["fx"], 0, k["cx"], 0, 0, k["fy"], k["cy"], 0, 0, 0, 1, 0, 0, 0, 0, 1]
    return " ".join(f"{v:.10g}" for v in m)


def _info(color_extrinsic: str = EYE) -> str:
    lines = {
        "m_colorWidth": COLOR_SIZE[1],
        "m_colorHeight": COLOR_SIZE[0],
        "m_depthWidth": DEPTH_SIZE[1],
        "m_depthHeight": DEPTH_SIZE[0],
        "m_calibrationColorIntrinsic": _intrinsic(COLOR_K),
        "m_calibrationColorExtrinsic": color_extrinsic,
        "m_calibrationDepthIntrinsic": _intrinsic(DEPTH_K),
        "m_calibrationDepthExtrinsic": EYE,
    }
    return "".join(f"{k} = {v}\n" for k, v in lines.items())


def _twelvescenes_room(root, info: str, frames: int = 4) -> np.ndarray:
    """``root/apt1/kitchen/``, as the real rooms are (no synth marker): colour from the colour
    camera (JPEG), depth from the depth camera at the same pose, the first frame the test."""
    from torchvision.io import encode_jpeg

    world_from_cam = trajectory(1, frames=frames, seed=3)
    rgb, _ = render_frames(world_from_cam, COLOR_SIZE, COLOR_K)
    _, depth = render_frames(world_from_cam, DEPTH_SIZE, DEPTH_K)
    files = {"info.txt": info.encode(), "split.txt": format_split(1, frames).encode()}
    for n in range(frames):
        files[f"data/frame-{n:06d}.color.jpg"] = encode_jpeg(rgb[n], quality=95).numpy().tobytes()
        files[f"data/frame-{n:06d}.depth.png"] = png_bytes(depth[n].numpy())
        files[f"data/frame-{n:06d}.pose.txt"] = format_pose(world_from_cam[n].numpy()).encode()
    unmark(write_tree(root / "apt1" / "kitchen", group_files(files)))
    return depth.numpy()


@pytest.mark.parametrize("shard", [COLOR_SIZE, (48, 64)], ids=["colour-size", "pooled"])
def test_twelvescenes_registration_is_the_colour_cameras_depth(shard):
    world_from_cam = trajectory(1, frames=3, seed=3)
    _, raw = render_frames(world_from_cam, DEPTH_SIZE, DEPTH_K)
    info = parse_info(_info())
    stored = np.stack(
        [register_to_shard(d.numpy(), "12scenes", COLOR_SIZE, shard, info) for d in raw]
    )
    _, truth = render_frames(world_from_cam, shard, scale_intrinsics(COLOR_K, COLOR_SIZE, shard))
    covered, spurious, far = _agreement(stored, truth.numpy())
    if shard == COLOR_SIZE:
        # Each 60x80 depth point lands on one of the 121x162 colour pixels (~ a quarter of
        # them have one): on those, median within 1 cm and >= 95% within 2 cm of the colour
        # camera's own depth (depth edges may differ).
        truth = truth.numpy().astype(np.float64)
        both = (stored > 0) & (truth > 0) & (truth != INVALID_DEPTH)
        diff = np.abs(stored - truth)[both]
        assert covered >= 0.18 and np.median(diff) < 10 and (diff <= 20).mean() >= 0.95
    else:
        # Min-pooled into the smaller shard (nearer than the pixel centre's ray on slanted
        # surfaces): 2% + 2 mm on >= 95% of the pixels, every pixel with depth.
        assert covered >= 0.98 and far <= 0.05, (covered, far)
    assert spurious <= 0.02


def test_twelvescenes_prepare_depth_takes_info_txt(tmp_path):
    raw = _twelvescenes_room(tmp_path / "raw", _info())
    prepare(PrepareConfig(root=tmp_path / "raw", out=tmp_path / "out", image_size=48, **OPTS))
    manifest, depth, q, t = _shard(tmp_path / "out", "apt1-kitchen")
    block = manifest["depth"]
    assert block["camera"] == manifest["options"]["depth_camera"] == "12scenes"
    assert block["image_size"] == [48, 64] and depth.shape == (3, 48, 64)
    assert block["label_from_color"] == np.eye(4).tolist()  # the poses are the colour camera's
    assert _k(manifest) == pytest.approx(scale_intrinsics(COLOR_K, COLOR_SIZE, (48, 64)))
    poses = pose_to_matrix(torch.from_numpy(q).double(), torch.from_numpy(t).double())
    _, truth = render_frames(poses, (48, 64), _k(manifest))
    covered, spurious, far = _agreement(depth, truth.numpy())
    assert covered >= 0.98 and spurious <= 0.02 and far <= 0.05, (covered, spurious, far)
    # The raw depth taken as the colour camera's (the 'synth' camera's view) is far worse.
    naive = (
        F.interpolate(
            torch.from_numpy(raw[1:]).float()[:, None], size=(48, 64), mode="nearest-exact"
        )[:, 0]
        .numpy()
        .astype(np.uint16)
    )
    assert _agreement(naive, truth.numpy())[2] > 4 * far + 0.05


def test_twelvescenes_extrinsics_other_than_identity_are_refused_before_work(tmp_path):
    _twelvescenes_room(tmp_path / "raw", _info("1 0 0 0.025 0 1 0 0 0 0 1 0 0 0 0 1"), frames=2)
    info = tmp_path / "raw" / "apt1" / "kitchen" / "info.txt"
    with pytest.raises(
        DataError,
        match=rf"^{info}: m_calibrationColorExtrinsic is not the "
        "identity .*undocumented",
    ):
        prepare(PrepareConfig(root=tmp_path / "raw", out=tmp_path / "out", **OPTS))
    assert not (tmp_path / "out" / "apt1-kitchen").exists()
    # Without depth the extrinsics are not used: the room prepares.
    prepare(PrepareConfig(root=tmp_path / "raw", out=tmp_path / "out", workers=0, progress=False))


@pytest.mark.parametrize("kind", ["color", "depth"])
def test_an_info_txt_size_other_than_the_images_is_refused_naming_both(tmp_path, kind):
    key = {"color": "m_colorWidth", "depth": "m_depthWidth"}[kind]
    width = {"color": COLOR_SIZE, "depth": DEPTH_SIZE}[kind][1]
    _twelvescenes_room(
        tmp_path / "raw", _info().replace(f"{key} = {width}", f"{key} = 640"), frames=2
    )
    h = {"color": COLOR_SIZE, "depth": DEPTH_SIZE}[kind][0]
    with pytest.raises(
        DataError,
        match=rf"^scene 'apt1-kitchen': info.txt: {key} x .* is "
        rf"640x{h}, but the {kind} images are {width}x{h} \(width x height\)",
    ):
        prepare(PrepareConfig(root=tmp_path / "raw", out=tmp_path / "out", **OPTS))
    assert not (tmp_path / "out" / "apt1-kitchen" / "manifest.json").exists()
    # --on-error skip skips every frame for it, and says so: the reason, counted.
    with pytest.raises(
        DataError,
        match=rf"no usable train frame, cannot compute image statistics: all \d+ were skipped, "
        rf"\d+ because info.txt: {key} x .* is 640x{h}, but the {kind} images",
    ):
        prepare(
            PrepareConfig(root=tmp_path / "raw", out=tmp_path / "skip", on_error="skip", **OPTS)
        )
    assert not (tmp_path / "skip" / "apt1-kitchen" / "manifest.json").exists()


def test_kinect_depth_camera_on_twelvescenes_is_refused_naming_the_scene(tmp_path):
    _twelvescenes_room(tmp_path / "raw", _info(), frames=2)
    with pytest.raises(
        DataError,
        match=r"^scene 'apt1-kitchen': --depth-camera kinect is "
        r"7-Scenes' .*info\.txt\): leave --depth-camera out",
    ):
        prepare(
            PrepareConfig(
                root=tmp_path / "raw", out=tmp_path / "out", depth_camera="kinect", **OPTS
            )
        )
    _kinect_scene(tmp_path / "seven", frames=2)
    with pytest.raises(
        DataError,
        match=r"^scene 'chess' \(.*\): --depth-camera 12scenes "
        "takes the cameras of a 12-Scenes room's info.txt, and this is a "
        "7scenes scene",
    ):
        prepare(
            PrepareConfig(
                root=tmp_path / "seven", out=tmp_path / "out", depth_camera="12scenes", **OPTS
            )
        )
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


# -- the camera of a scene hgloc synth wrote -------------------------------------------------


@pytest.mark.parametrize(
    ("layout", "zipped", "scene"),
    [
        ("7scenes", False, "room"),
        ("7scenes", True, "room"),
        ("12scenes", False, "apt1-room"),
        ("12scenes", True, "apt1-room"),
    ],
    ids=["7scenes-folder", "7scenes-zip", "12scenes-folder", "12scenes-zip"],
)
def test_a_scene_synth_wrote_gets_the_renderers_camera(layout, zipped, scene, tmp_path):
    synth_scene(
        tmp_path / "raw",
        scene=scene,
        train_seqs=(1,),
        test_seqs=(2,),
        frames=3,
        image_size=(24, 32),
        progress=False,
        layout=layout,
        zipped=zipped,
    )
    prepare(PrepareConfig(root=tmp_path / "raw", out=tmp_path / "out", image_size=12, **OPTS))
    manifest, _, _, _ = _shard(tmp_path / "out", scene)
    assert manifest["depth"]["camera"] == manifest["options"]["depth_camera"] == "synth"
    assert manifest["depth"]["label_from_color"] == np.eye(4).tolist()
    k = {"fx": 585 * 32 / 640, "fy": 585 * 24 / 480, "cx": 320 * 32 / 640, "cy": 240 * 24 / 480}
    assert _k(manifest) == pytest.approx(scale_intrinsics(k, (24, 32), (12, 16)))
    if layout == "12scenes":  # the renderer's camera is the one its info.txt gives
        color = manifest["source"]["intrinsics"]["color"]
        assert _k(manifest) == pytest.approx(scale_intrinsics(color, (24, 32), (12, 16)))


def test_without_the_marker_a_sevenscenes_scene_gets_the_kinect(tmp_path):
    synth_scene(
        tmp_path / "raw",
        scene="room",
        train_seqs=(1,),
        test_seqs=(2,),
        frames=2,
        image_size=(24, 32),
        progress=False,
    )
    (tmp_path / "raw" / "room" / MARKER).unlink()
    prepare(PrepareConfig(root=tmp_path / "raw", out=tmp_path / "out", image_size=12, **OPTS))
    manifest, _, _, _ = _shard(tmp_path / "out", "room")
    assert manifest["depth"]["camera"] == "kinect"
    # --depth-camera wins over the detection.
    prepare(
        PrepareConfig(
            root=tmp_path / "raw", out=tmp_path / "o2", image_size=12, depth_camera="synth", **OPTS
        )
    )
    assert _shard(tmp_path / "o2", "room")[0]["depth"]["camera"] == "synth"


def test_depth_camera_needs_depth(tmp_path):
    with pytest.raises(ValueError, match="--depth-camera applies with --depth"):
        prepare(
            PrepareConfig(
                root=tmp_path, out=tmp_path / "out", depth_camera="synth", workers=0, progress=False
            )
        )
