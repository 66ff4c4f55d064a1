"""hgloc.losses: the paper's loss and learned weighting."""

from __future__ import annotations

import pytest
import torch

from hgloc.losses import LearnedPoseLoss, PoseLoss, build_loss


def _batch(dtype=torch.float64, requires_grad=False):
    g = torch.Generator().manual_seed(0)
    q_true = torch.randn(6, 4, generator=g, dtype=dtype)
    q_true = q_true / q_true.norm(dim=-1, keepdim=True)
    q_true = torch.where(q_true[:, :1] < 0, -q_true, q_true)
    q_pred = torch.randn(6, 4, generator=g, dtype=dtype).requires_grad_(requires_grad)
    t_true = torch.randn(6, 3, generator=g, dtype=dtype)
    t_pred = torch.randn(6, 3, generator=g, dtype=dtype).requires_grad_(requires_grad)
    return q_pred, t_pred, q_true, t_true


def test_pose_loss_formula():
    q_pred, t_pred, q_true, t_true = _batch()
    total, parts = PoseLoss(beta=5.0)(q_pred, t_pred, q_true, t_true)
    lt = (t_true - t_pred).norm(dim=-1).mean()
    lq = (q_true - q_pred / q_pred.norm(dim=-1, keepdim=True)).norm(dim=-1).mean()
    assert torch.allclose(parts["loss_t"], lt) and torch.allclose(parts["loss_q"], lq)
    assert torch.allclose(total, lt + 5.0 * lq)


def test_pose_loss_scale_invariant_in_prediction_and_zero_at_fit():
    q_pred, t_pred, q_true, t_true = _batch()
    loss = PoseLoss(beta=3.0)
    assert torch.allclose(
        loss(q_pred, t_pred, q_true, t_true)[0], loss(7 * q_pred, t_pred, q_true, t_true)[0]
    )
    q = q_true.clone().requires_grad_(True)
    t = t_true.clone().requires_grad_(True)
    total, _ = loss(q, t, q_true, t_true)
    total.backward()
    assert total.item() < 1e-12
    assert torch.isfinite(q.grad).all() and torch.isfinite(t.grad).all()


def test_learned_loss_initial_values_and_formula():
    loss = LearnedPoseLoss()
    assert loss.s_t.item() == 0.0 and loss.s_q.item() == -3.0
    assert {n for n, _ in loss.named_parameters()} == {"s_t", "s_q"}
    q_pred, t_pred, q_true, t_true = _batch(torch.float32)
    total, parts = loss(q_pred, t_pred, q_true, t_true)
    expected = parts["loss_t"] + parts["loss_q"] * torch.exp(torch.tensor(3.0)) - 3.0
    assert torch.allclose(total, expected)
    total.backward()
    assert loss.s_t.grad is not None and loss.s_q.grad is not None


def test_gradcheck():
    q_pred, t_pred, q_true, t_true = _batch(requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda q, t: PoseLoss(2.0)(q, t, q_true, t_true)[0], (q_pred, t_pred)
    )
    learned = LearnedPoseLoss().double()
    assert torch.autograd.gradcheck(lambda q, t: learned(q, t, q_true, t_true)[0], (q_pred, t_pred))


def test_build_loss():
    assert isinstance(build_loss("beta", 4.0), PoseLoss)
    assert isinstance(build_loss("learned"), LearnedPoseLoss)
    with pytest.raises(ValueError, match="unknown loss"):
        build_loss("l1")
    with pytest.raises(ValueError, match="positive"):
        PoseLoss(0.0)
