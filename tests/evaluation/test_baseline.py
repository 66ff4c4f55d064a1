"""hgloc.evaluation.baseline: the mean pose, and the baseline summary it gives."""

from __future__ import annotations

import math

import torch

from hgloc.evaluation.baseline import mean_pose


def _q_z(deg: float) -> list[float]:
    return [math.cos(math.radians(deg) / 2), 0.0, 0.0, math.sin(math.radians(deg) / 2)]


def test_mean_pose_is_sign_invariant_and_the_centroid():
    q = torch.tensor([_q_z(10), _q_z(-10), [-v for v in _q_z(10)], [-v for v in _q_z(-10)]])
    t = torch.tensor([[0.0, 0, 0], [2, 0, 0], [0, 4, 0], [2, 4, 6]])
    q_mean, t_mean = mean_pose(q, t)
    # +-10 degrees about z average to the identity, whatever the quaternions' signs.
    assert torch.allclose(q_mean, torch.tensor([1.0, 0, 0, 0]), atol=1e-6)
    assert torch.allclose(t_mean, torch.tensor([1.0, 2.0, 1.5]))
    assert q_mean.dtype == torch.float32 and t_mean.dtype == torch.float32


def test_mean_pose_of_one_rotation_is_that_rotation_with_w_positive():
    q = torch.tensor([[-v for v in _q_z(30)]] * 3)
    q_mean, _ = mean_pose(q, torch.zeros(3, 3))
    assert bool(q_mean[0] > 0)
    assert torch.allclose(q_mean, torch.tensor(_q_z(30)), atol=1e-6)
