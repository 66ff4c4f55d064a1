"""Pose regression losses: the paper's fixed-beta loss and learned homoscedastic weighting."""

from __future__ import annotations

import torch
from torch import nn

from hgloc.geometry import as_tensor, normalize_quaternion, safe_norm, translation_error

__all__ = ["LOSSES", "LearnedPoseLoss", "PoseLoss", "build_loss"]

#: ``--loss`` values: the paper's fixed beta, or learned homoscedastic weighting.
LOSSES = ("beta", "learned")


def _pose_terms(q_pred, t_pred, q_true, t_true) -> tuple[torch.Tensor, torch.Tensor]:
    """Return batch means of ``||t - t^||`` and ``||q - q^/||q^|| ||``."""
    # Zero-safe norms keep the gradient finite at a perfect fit.
    loss_t = translation_error(t_pred, t_true).mean()
    loss_q = safe_norm(as_tensor(q_true) - normalize_quaternion(q_pred, invalid="nan")).mean()
    return loss_t, loss_q


class PoseLoss(nn.Module):
    """The loss of Melekhov et al. (eq. 1), after PoseNet: ``||t - t^|| + beta ||q - q^/||q^|| ||``.

    ``q`` (ground truth, wxyz, unit, ``w >= 0``) and ``t`` are the targets, ``q^``/``t^`` the
    predictions; norms are Euclidean and the result is the mean over the batch. The paper
    tunes ``beta`` between 1 and 10.

    Forward returns ``(total, {"loss_t": ..., "loss_q": ...})`` with scalar tensors.
    """

    def __init__(self, beta: float = 1.0) -> None:
        """Build the loss.

        Args:
            beta: weight of the orientation term; must be positive.

        Raises:
            ValueError: ``beta`` is not positive.
        """
        super().__init__()
        if not beta > 0:
            raise ValueError(f"beta must be positive, got {beta}")
        self.beta = float(beta)

    def forward(self, q_pred, t_pred, q_true, t_true):
        """Return the batch loss and its two terms.

        Args:
            q_pred: predicted quaternions, wxyz ``(B, 4)``, not necessarily unit (normalised
                here; a (near) zero one gives a NaN loss rather than an exception).
            t_pred: predicted camera centres ``(B, 3)``, metres.
            q_true: ground-truth unit wxyz quaternions ``(B, 4)`` with ``w >= 0``.
            t_true: ground-truth camera centres ``(B, 3)``, metres.

        Returns:
            ``(total, {"loss_t": ..., "loss_q": ...})``: scalar tensors, the terms being the
            batch means of the translation and orientation distances.
        """
        loss_t, loss_q = _pose_terms(q_pred, t_pred, q_true, t_true)
        return loss_t + self.beta * loss_q, {"loss_t": loss_t, "loss_q": loss_q}

    def extra_repr(self) -> str:
        """Return ``beta=<beta>``, shown in the module's ``repr``."""
        return f"beta={self.beta:g}"


class LearnedPoseLoss(nn.Module):
    """Learned homoscedastic weighting (Kendall & Cipolla, CVPR 2017, eq. 12).

    ``L = L_t exp(-s_t) + s_t + L_q exp(-s_q) + s_q`` with learnable log-variances
    ``s_t, s_q``, initialised as in that paper to ``s_t = 0`` and ``s_q = -3``. The terms
    ``L_t``, ``L_q`` are those of :class:`PoseLoss`. Its parameters must be given to the
    optimiser alongside the model's.

    Forward returns ``(total, {"loss_t", "loss_q", "s_t", "s_q"})``.
    """

    def __init__(self, s_t: float = 0.0, s_q: float = -3.0) -> None:
        """Build the loss with its two learnable log-variances.

        Args:
            s_t: initial log-variance of the translation term.
            s_q: initial log-variance of the orientation term.
        """
        super().__init__()
        self.s_t = nn.Parameter(torch.tensor(float(s_t)))
        self.s_q = nn.Parameter(torch.tensor(float(s_q)))

    def forward(self, q_pred, t_pred, q_true, t_true):
        """Return the weighted batch loss, its two terms and the current log-variances.

        Args:
            q_pred: predicted quaternions, wxyz ``(B, 4)``, not necessarily unit (normalised
                here; a (near) zero one gives a NaN loss rather than an exception).
            t_pred: predicted camera centres ``(B, 3)``, metres.
            q_true: ground-truth unit wxyz quaternions ``(B, 4)`` with ``w >= 0``.
            t_true: ground-truth camera centres ``(B, 3)``, metres.

        Returns:
            ``(total, {"loss_t", "loss_q", "s_t", "s_q"})``: scalar tensors; ``s_t`` and
            ``s_q`` are detached copies of the parameters, for logging.
        """
        loss_t, loss_q = _pose_terms(q_pred, t_pred, q_true, t_true)
        s_t, s_q = self.s_t.to(loss_t.dtype), self.s_q.to(loss_q.dtype)
        total = loss_t * torch.exp(-s_t) + s_t + loss_q * torch.exp(-s_q) + s_q
        parts = {
            "loss_t": loss_t,
            "loss_q": loss_q,
            "s_t": self.s_t.detach(),
            "s_q": self.s_q.detach(),
        }
        return total, parts


def build_loss(kind: str, beta: float = 1.0) -> nn.Module:
    """Return the loss named ``kind``: ``"beta"`` (:class:`PoseLoss`) or ``"learned"``.

    Args:
        kind: a ``--loss`` value (:data:`LOSSES`): ``"beta"`` or ``"learned"``
            (:class:`LearnedPoseLoss`, initialised as in its paper).
        beta: the orientation weight of ``"beta"``; ignored by ``"learned"``.

    Raises:
        ValueError: an unknown ``kind``, or a ``beta`` that is not positive.
    """
    if kind == "beta":
        return PoseLoss(beta)
    if kind == "learned":
        return LearnedPoseLoss()
    raise ValueError(f"unknown loss {kind!r}: expected one of {', '.join(LOSSES)}")
