"""Stopping a diverging run: non-finite losses, gradients and weights, with no sync per step."""

from __future__ import annotations

import math
from pathlib import Path

import torch

from hgloc.checkpoint import load_checkpoint
from hgloc.core.errors import CheckpointError, DivergenceError

__all__ = ["CHECK_EVERY", "check_weights", "grad_norm", "raise_if_diverged"]


def grad_norm(params) -> torch.Tensor:
    """Return the total 2-norm of the parameters' gradients, as a 0-dim tensor (no sync).

    Args:
        params: the parameters; those without a gradient are left out (none: 0).
    """
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(())
    if hasattr(torch.nn.utils, "get_total_norm"):
        return torch.nn.utils.get_total_norm(grads)
    return torch.stack(torch._foreach_norm(grads)).norm()


#: Steps between the checks for a non-finite loss or gradient (each check syncs the device).
CHECK_EVERY = 10


def raise_if_diverged(first_bad: torch.Tensor, config, epoch: int, steps: int):
    """Raise when a non-finite step was recorded (a sync: it reads ``first_bad``).

    Args:
        first_bad: ``(5,)`` float64: the first non-finite step of the epoch, its loss,
            loss_t, loss_q and gradient norm; all NaN when there was none.
        config: the run's configuration (its folder, ``--lr`` and ``--precision``).
        epoch: the epoch (1-based), for the message.
        steps: the epoch's number of steps, for the message.

    Raises:
        DivergenceError: naming the step and its values, the last good ``last.pt`` and
            what to try.
    """
    step, loss, loss_t, loss_q, norm = first_bad.tolist()
    if math.isnan(step):
        return
    raise DivergenceError(
        f"training diverged at epoch {epoch}, step {int(step)}/{steps}: loss {loss:.4g} "
        f"(t {loss_t:.4g}, q {loss_q:.4g}), gradient norm {norm:.4g}. "
        + last_good(Path(config.out))
        + f" Try a lower --lr (this run: {config.lr:g}) or --precision fp32"
        f" (this run: {config.precision}), then continue with --resume and the new settings."
    )


def last_good(out: Path) -> str:
    """Return the sentence of a divergence message that names the last good checkpoint.

    Args:
        out: the run folder; its ``last.pt``, if any, holds the last good state.
    """
    path = out / "last.pt"
    if path.is_file():
        try:
            epoch = load_checkpoint(path)["epoch"]
        except CheckpointError:
            epoch = "?"
        return f"No checkpoint holds the diverged weights; {path} (epoch {epoch}) is the last good state."
    return "No checkpoint holds the diverged weights; none was written before (restart with --overwrite)."


def check_weights(model: torch.nn.Module, out: Path, epoch: int) -> None:
    """Refuse weights that became non-finite, before anything is saved.

    Args:
        model: the model trained.
        out: the run folder, for the message (:func:`last_good`).
        epoch: the epoch (1-based), for the message.

    Raises:
        DivergenceError: how many parameter tensors hold a NaN or infinity.
    """
    bad = sum(int(not bool(torch.isfinite(p).all())) for p in model.parameters())
    if bad:
        raise DivergenceError(
            f"training diverged in epoch {epoch}: {bad} parameter tensor(s) became non-finite. "
            + last_good(out)
            + " Try a lower --lr or --precision fp32, then continue with --resume."
        )
