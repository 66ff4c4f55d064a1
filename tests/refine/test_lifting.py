"""Keypoints lifted through registered depth: exact on a plane, holes and edges rejected."""

from __future__ import annotations

import torch

from hgloc.refine.lifting import lift_keypoints, to_world

K = torch.tensor([[50.0, 0.0, 15.5], [0.0, 50.0, 11.5], [0.0, 0.0, 1.0]])


def test_points_on_a_plane_are_exact_and_in_the_camera_frame():
    depth = torch.full((24, 32), 2.0)
    kp = torch.tensor([[15.5, 11.5], [3.0, 4.0], [30.0, 20.0]])
    points, valid = lift_keypoints(kp, depth, K)
    assert valid.all() and points.dtype == torch.float64
    # round to the pixel for the depth, the keypoint itself for the ray
    expect = torch.stack(
        [(kp[:, 0] - 15.5) / 50 * 2, (kp[:, 1] - 11.5) / 50 * 2, torch.full((3,), 2.0)], 1
    )
    assert torch.allclose(points, expect.double(), atol=1e-9)


def test_holes_depth_edges_and_outside_points_are_dropped():
    depth = torch.full((24, 32), 2.0)
    depth[5, 5] = 0.0  # a hole: its 3x3 neighbours are dropped too
    depth[:, 20:] = 3.0  # a step from 2 m to 3 m at column 20
    kp = torch.tensor(
        [[6.0, 6.0], [19.0, 10.0], [20.0, 10.0], [25.0, 10.0], [40.0, 3.0], [10.0, 15.0]]
    )
    points, valid = lift_keypoints(kp, depth, K)
    assert valid.tolist() == [False, False, False, True, False, True]
    assert (points[~valid] == 0).all()
    assert torch.isclose(points[3, 2], torch.tensor(3.0, dtype=torch.float64))


def test_a_gentle_slope_is_kept_and_the_tolerance_decides():
    depth = 2.0 + 0.01 * torch.arange(32.0).expand(24, 32)  # 0.5% per pixel
    kp = torch.tensor([[10.0, 10.0]])
    assert lift_keypoints(kp, depth, K)[1].item()
    assert not lift_keypoints(kp, depth, K, edge=0.005)[1].item()


def test_to_world_applies_the_camera_pose():
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    T[:3, 3] = torch.tensor([1.0, 2.0, 3.0])
    out = to_world(torch.tensor([[1.0, 0.0, 2.0]], dtype=torch.float64), T)
    assert torch.allclose(out, torch.tensor([[1.0, 3.0, 5.0]], dtype=torch.float64))
