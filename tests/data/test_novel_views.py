"""hgloc.data.novel_views: the manifest's camera, the share replaced, rejection, labels."""

from __future__ import annotations

import pytest
import torch

from hgloc.core.errors import DataError
from hgloc.data.novel_views import NovelViews, check_depth, depth_camera, smallest_fraction

K = torch.tensor([[40.0, 0, 20], [0, 40.0, 15], [0, 0, 1]])


def _batch(b=4, depth_mm=2000):
    g = torch.Generator().manual_seed(0)
    image = torch.randint(0, 256, (b, 3, 30, 40), generator=g, dtype=torch.uint8)
    depth = torch.full((b, 1, 30, 40), depth_mm, dtype=torch.int32)
    q = torch.tensor([[1.0, 0, 0, 0]]).repeat(b, 1)
    return image, depth, q, torch.zeros(b, 3)


def _views(**kw):
    base = dict(fraction=0.5, shift_m=0.1, rot_deg=5.0, min_valid=0.0)
    return NovelViews(K, None, (0.5, 0.5, 0.5), **{**base, **kw})


def test_half_the_batch_replaced_with_moved_labels():
    image, depth, q, t = _batch()
    img2, q2, t2, used = _views()(image, depth, q, t, torch.Generator().manual_seed(1))
    assert int(used) == 2 and _views().count(5) == 3  # round half up
    assert torch.equal(img2[2:], image[2:]) and torch.equal(t2[2:], t[2:])
    assert not torch.equal(img2[:2], image[:2])
    shift = t2[:2].norm(dim=1)
    assert (shift > 0).all() and (shift <= 0.1 + 1e-6).all()  # the camera moved <= 0.1 m


def test_views_below_min_valid_keep_the_original_frame():
    image, depth, q, t = _batch(depth_mm=0)  # no depth: nothing valid
    img2, q2, t2, used = _views(min_valid=0.5)(image, depth, q, t, torch.Generator())
    assert int(used) == 0 and torch.equal(img2, image) and torch.equal(t2, t)


def test_same_generator_seed_same_views():
    args = _batch()
    a = _views()(*args, torch.Generator().manual_seed(7))
    b = _views()(*args, torch.Generator().manual_seed(7))
    assert all(torch.equal(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize("depth", [False, True])
def test_depth_camera_refuses_scenes_without_registered_depth(depth):
    with pytest.raises(DataError, match="prepare --depth"):
        depth_camera({"depth": depth}, "DATA/scene")


def test_depth_camera_label_convention():
    block = {
        "registered": True,
        "intrinsics": {"fx": 40, "fy": 40, "cx": 20, "cy": 15},
        "label_from_color": [[1, 0, 0, 0.1], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
    }
    cam = depth_camera({"depth": block}, "x", "original")
    assert torch.equal(cam["K"], K) and cam["label_from_color"][0, 3] == 0.1
    assert depth_camera({"depth": block}, "x", "dslam")["label_from_color"] is None


class _Frames:
    """A split of ``n`` frames whose depth is ``depth_of(i)`` (H, W) millimetres."""

    def __init__(self, n, depth_of):
        self.n, self.depth_of, self.read = n, depth_of, []

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        self.read.append(i)
        return {"depth": self.depth_of(i)[None]}


@pytest.mark.parametrize("value", [0, 65535])
def test_check_depth_refuses_depth_that_leaves_no_view(value):
    frames = _Frames(100, lambda i: torch.full((6, 8), value, dtype=torch.int32))
    with pytest.raises(
        DataError,
        match=r"^DATA/s: --novel-views: the depth maps leave no usable "
        r"view: of 32 training frames read, the best has depth on 0.0% ",
    ):
        check_depth(frames, 0.0, "DATA/s")
    assert len(frames.read) == 32 and frames.read[0] == 0 and frames.read[-1] == 99


def test_check_depth_compares_the_best_frame_with_min_valid():
    def quarter(i):  # depth on a quarter of the pixels, more on frame 7
        d = torch.zeros(4, 4, dtype=torch.int32)
        d[: 2 if i == 7 else 1] = 1500
        return d

    assert check_depth(_Frames(8, quarter), 0.5, "x") == 0.5
    with pytest.raises(DataError, match=r"best has depth on 50.0% .*--view-min-valid 0.6 needs"):
        check_depth(_Frames(8, quarter), 0.6, "x")


def test_stored_65535_is_no_depth_when_warping():
    image, depth, q, t = _batch(depth_mm=65535)
    *_, frac = _views().warp(image, depth, q, t, torch.Generator().manual_seed(1))
    assert torch.equal(frac, torch.zeros(4))


def test_smallest_fraction_is_one_frame_of_the_batch():
    views = _views(fraction=smallest_fraction(8))
    assert views.count(8) == 1 and _views(fraction=0.99 * smallest_fraction(8)).count(8) == 0


@pytest.mark.parametrize(
    ("shift", "rot", "flag"),
    [
        (float("nan"), 5.0, "--view-shift"),
        (1e9, 5.0, "--view-shift"),
        (-0.1, 5.0, "--view-shift"),
        (0.1, 720.0, "--view-rot"),
        (0.1, float("inf"), "--view-rot"),
        (0.1, float("nan"), "--view-rot"),
    ],
)
def test_view_motion_is_bounded_for_train_and_views(tmp_path, capsys, shift, rot, flag):
    """train accepted --view-rot 720 and --view-shift 1e9 (only >= 0 was checked)."""
    from hgloc.cli.main import main
    from hgloc.data.novel_views import check_view_motion
    from tests.helpers import train_cli

    check_view_motion(10.0, 180.0)  # the bounds themselves are allowed
    with pytest.raises(ValueError, match=f"^{flag} must be a finite value from 0 to"):
        check_view_motion(shift, rot)
    argv = train_cli(
        tmp_path / "nowhere",
        "room",
        tmp_path / "run",
        "--novel-views",
        "0.5",
        "--view-shift",
        str(shift),
        "--view-rot",
        str(rot),
    )
    assert main(argv) == 2
    assert f"hgloc train: error: {flag} must be" in capsys.readouterr().err
