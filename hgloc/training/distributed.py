"""torch.distributed helpers for training under ``torchrun`` (gloo on CPU, NCCL on CUDA)."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

__all__ = [
    "DistInfo",
    "agreed",
    "all_reduce_sum",
    "average_gradients",
    "init_distributed",
    "shutdown",
]


@dataclass(frozen=True)
class DistInfo:
    """This process's place in the job: global rank, world size, local rank on its node."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        """True on rank 0, the process that validates and writes files."""
        return self.rank == 0


def init_distributed(device_kind: str) -> DistInfo:
    """Join the process group that ``torchrun`` describes (``WORLD_SIZE > 1``), if any.

    In a single process (``WORLD_SIZE`` unset or 1) no group is joined.

    Args:
        device_kind: ``"cuda"`` (the NCCL backend) or anything else (gloo).

    Returns:
        This process's rank, the world size and the local rank (``LOCAL_RANK``).
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device_kind == "cuda" else "gloo")
    return DistInfo(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def shutdown(info: DistInfo) -> None:
    """Leave the process group joined by :func:`init_distributed`, if any.

    Args:
        info: what :func:`init_distributed` returned.
    """
    if info.world > 1 and dist.is_initialized():
        dist.destroy_process_group()


def average_gradients(module: torch.nn.Module) -> None:
    """All-reduce the gradients of ``module``'s parameters to their mean over ranks.

    DDP averages its wrapped model's gradients; parameters outside it (the learned loss
    weights) need this, or the ranks' copies would drift apart. A collective: every rank
    calls it.

    Args:
        module: the module whose gradients are averaged in place (the loss).
    """
    for p in module.parameters():
        if p.grad is not None:
            dist.all_reduce(p.grad)
            p.grad /= dist.get_world_size()


def all_reduce_sum(values: torch.Tensor, info: DistInfo) -> torch.Tensor:
    """Return ``values`` summed over all ranks (unchanged in a single process).

    A collective under torchrun: every rank calls it. ``values`` itself is not modified.

    Args:
        values: a tensor on the process group's device (CUDA for NCCL).
        info: this process's rank and the world size.
    """
    if info.world > 1:
        values = values.clone()
        dist.all_reduce(values)
    return values


def agreed(stop, d, device) -> bool:
    """Return whether any rank was asked to stop (a collective under torchrun: all call it).

    Args:
        stop: this process's :class:`~hgloc.training.signals.StopSignals`.
        d: this process's rank and the world size.
        device: the process group's device, where the flag is reduced.
    """
    if d.world <= 1:
        return stop.requested
    flag = torch.tensor([1.0 if stop.requested else 0.0], device=device)
    dist.all_reduce(flag, op=dist.ReduceOp.MAX)
    return bool(flag.item())
