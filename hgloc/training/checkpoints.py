"""A run's checkpoints: what they hold, when ``last.pt`` is due, and the position inside an epoch.

:class:`Trained` is what a run trains and its checkpoints hold (the model, its loss, the
optimiser and the schedule); :class:`Checkpoints` is the run folder's bookkeeping (where they
go, what describes them, the best validation score so far, which state ``last.pt`` holds and
when it was written) and the policy: ``last.pt`` every ``--save-every`` epochs, every
``--save-every-min`` minutes and at the end; ``best.pt`` on a better validation score (or at
the end, if none wrote one). A run stopped inside an epoch (:class:`Stop`) leaves its position
in ``last.pt`` (:func:`stop_position`); :func:`read_position` reads it back for ``--resume``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from hgloc.checkpoint import save_run_checkpoint, trained_pose_source
from hgloc.core.errors import CheckpointError
from hgloc.training.config import TrainConfig
from hgloc.training.distributed import DistInfo

__all__ = ["Checkpoints", "Stop", "Trained", "read_position", "stop_position"]


@dataclass
class Stop(Exception):
    """Raised inside an epoch when the run is to stop there (after ``step`` of ``steps``)."""

    step: int
    steps: int
    sums: torch.Tensor
    seen: int
    elapsed: float


@dataclass(kw_only=True)
class Trained:
    """What a run trains, and what its checkpoints hold."""

    net: torch.nn.Module  # the model, or its DDP wrapper (compiled with --compile)
    model: torch.nn.Module
    loss_fn: torch.nn.Module
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LRScheduler
    params: list = field(init=False, repr=False)  # what the optimiser updates (gradient norm)

    def __post_init__(self) -> None:
        """Collect :attr:`params` from the optimiser's parameter groups."""
        self.params = [p for g in self.opt.param_groups for p in g["params"]]


@dataclass(kw_only=True)
class Checkpoints:
    """The run folder's checkpoints: where they go, what describes them, when they are due."""

    out: Path
    full_config: dict  # RUN/config.json, inside every checkpoint
    stats: dict
    validation: str  # the held-out split's description: what best.pt was selected on
    best: float = math.inf  # the best validation score so far
    saved: tuple[int, int] | None = None  # (epochs done, steps into the next) of last.pt
    saved_at: float = 0.0  # time.monotonic() of the last last.pt write (or of the start)
    data: dict = field(default_factory=dict)  # what every checkpoint records of the data

    def write(
        self,
        name: str,
        trained: Trained,
        config: TrainConfig,
        epoch: int,
        selected_on: str,
        **resumable,
    ) -> None:
        """Write checkpoint ``name`` into the run folder (:func:`save_run_checkpoint`).

        Args:
            name: the file name in the run folder: ``last.pt``, ``best.pt`` or ``final.pt``.
            trained: the model (and, for ``last.pt``, what ``resumable`` takes from it).
            config: the run's configuration (crop size, scene, number of epochs).
            epoch: the number of epochs completed.
            selected_on: why it is written: ``"end of schedule"`` or ``"validation: ..."``.
            **resumable: for ``last.pt``: ``optimizer``, ``scheduler``, ``loss_fn`` and
                ``extra`` (the mid-epoch ``position``), as :func:`save_run_checkpoint`
                takes them; none for a lean checkpoint.
        """
        c = config
        save_run_checkpoint(
            self.out / name,
            trained.model,
            train_config=self.full_config,
            stats=self.stats,
            crop_size=c.crop_size,
            scene=c.scene,
            epoch=epoch,
            epochs=c.epochs,
            best=self.best,
            selected_on=selected_on,
            data=self.data,
            **resumable,
        )

    def due(self, config: TrainConfig, epoch: int) -> bool:
        """Whether ``last.pt`` is to be written after ``epoch``.

        It is after the last epoch, every ``--save-every`` epochs, and once
        ``--save-every-min`` minutes have passed since the last write (:attr:`saved_at`).

        Args:
            config: the run's configuration.
            epoch: the epoch just completed (1-based).
        """
        c = config
        if epoch == c.epochs or (c.save_every and epoch % c.save_every == 0):
            return True
        return time.monotonic() - self.saved_at >= c.save_every_min * 60

    def improved(self, config: TrainConfig, record: dict, epoch: int) -> bool:
        """Whether ``record``'s validation makes a ``best.pt`` (:attr:`best` is updated).

        A finite score below :attr:`best` does; so does the last epoch's, whatever its
        score, when no ``best.pt`` was written before (every validated run has one).

        Args:
            config: the run's configuration.
            record: the epoch's ``metrics.jsonl`` record; without ``val`` (no validation
                this epoch) it never makes one.
            epoch: the epoch just completed (1-based).
        """
        if "val" not in record:
            return False
        score = record["val"]["score"]
        # A non-finite score never counts as better, but the last epoch writes a best.pt if
        # no validation produced one, so every validated run has one.
        better = math.isfinite(score) and score < self.best
        last = epoch == config.epochs and not (self.out / "best.pt").exists()
        if better or last:
            self.best = score if better else self.best
            return True
        return False


def stop_position(
    done: int, stopped: Stop, config: TrainConfig, d: DistInfo, device: torch.device
) -> dict:
    """The position ``last.pt`` records for a run stopped in epoch ``done + 1``.

    Under torchrun every rank must call it: each rank's RNG states and loss sums are gathered.

    Args:
        done: the number of whole epochs completed.
        stopped: where the epoch stopped (step, steps, the running loss sums).
        config: the run's configuration (its batch size and seed are recorded).
        d: this process's rank and the world size.
        device: the training device; on CUDA its RNG state is recorded too.

    Returns:
        ``{epoch, step, steps, elapsed, world, batch_size, seed, ranks}``, ``ranks`` one
        ``{cpu_rng, cuda_rng, sums, seen}`` per rank, in rank order.
    """
    mine = {
        "cpu_rng": torch.get_rng_state(),
        "cuda_rng": torch.cuda.get_rng_state(device) if device.type == "cuda" else None,
        "sums": stopped.sums.detach().cpu(),
        "seen": stopped.seen,
    }
    ranks = [mine]
    if d.world > 1:
        ranks = [None] * d.world
        torch.distributed.all_gather_object(ranks, mine)
    return {
        "epoch": done + 1,
        "step": stopped.step,
        "steps": stopped.steps,
        "elapsed": stopped.elapsed,
        "world": d.world,
        "batch_size": config.batch_size,
        "seed": config.seed,
        "ranks": ranks,
    }


def _differences(ckpt: dict, config: TrainConfig, d: DistInfo, data: dict | None) -> list:
    """``(as stopped, as now)`` for each setting that an exact mid-epoch resume needs unchanged.

    The settings: processes, ``--batch-size``, ``--seed``, ``--scene``, the data; only those
    that differ are listed.
    """
    pos = ckpt["position"]
    words = {"world": "{} process(es)", "batch_size": "--batch-size {}", "seed": "--seed {}"}
    need = {"world": d.world, "batch_size": config.batch_size, "seed": config.seed}
    diffs = [(words[k].format(pos[k]), words[k].format(v)) for k, v in need.items() if pos[k] != v]
    if ckpt.get("scene") not in (None, config.scene):
        diffs.append((f"--scene {ckpt['scene']}", f"--scene {config.scene}"))
    # A last.pt written before checkpoints carried the fingerprint is not checked for it.
    saved, now = ckpt.get("data_fingerprint"), (data or {}).get("data_fingerprint")
    if saved and now and saved != now:
        was = (ckpt.get("train_config") or {}).get("data", "?")
        diffs.append(
            (
                f"data {was} (fingerprint {saved})",
                f"data {Path(config.data).resolve()} (fingerprint {now})",
            )
        )
    return diffs


def read_position(
    path: Path, config: TrainConfig, d: DistInfo, data: dict | None = None
) -> dict | None:
    """Return this rank's mid-epoch position stored in ``last.pt`` (None at an epoch end).

    Args:
        path: the run's ``last.pt``.
        config: the resuming run's configuration (batch size, seed, scene, data).
        d: this process's rank and the world size.
        data: this run's :func:`hgloc.checkpoint.data_description`, whose fingerprint must
            be the stopped run's (a ``last.pt`` without one is not checked for it), and whose
            pose set must be the one the run trained on (checked at any resume, mid-epoch or
            not; a ``last.pt`` written before checkpoints named their pose set trained on
            ``original``, :func:`hgloc.checkpoint.trained_pose_source`, and is never
            continued on another set). None: neither is checked.

    Returns:
        ``{epoch, step, steps, elapsed, seen, sums, cpu_rng, cuda_rng}``: the epoch (1-based)
        and step it stopped after, and this rank's running sums and RNG states; None when
        ``last.pt`` was written at the end of an epoch.

    Raises:
        CheckpointError: the position cannot be continued exactly with this configuration
            (naming every setting that differs: processes, batch size, seed, scene, data), or
            the run trained on another pose set.
    """
    # mmap: only the small position is read; the weights were loaded already.
    ckpt = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    trained, now = trained_pose_source(ckpt), (data or {}).get("pose_source")
    if now and trained != now:  # any resume, at an epoch end too
        raise CheckpointError(
            f"--resume: {path} was trained on the {trained} poses, not the {now} "
            f"ones (--pose-source): continue it with --pose-source {trained}"
        )
    pos = ckpt.get("position")
    if pos is None:
        return None
    diffs = _differences(ckpt, config, d, data)
    if diffs:
        raise CheckpointError(
            f"--resume: {path} stopped in the middle of epoch {pos['epoch']} (step "
            f"{pos['step']}/{pos['steps']}) of a run with {', '.join(a for a, _ in diffs)}; "
            f"continuing it exactly needs the same, not {', '.join(b for _, b in diffs)}"
        )
    mine = pos["ranks"][d.rank]
    return {
        **{k: pos[k] for k in ("epoch", "step", "steps", "elapsed")},
        "seen": int(mine["seen"]),
        "sums": mine["sums"].clone(),
        "cpu_rng": mine["cpu_rng"].clone(),
        "cuda_rng": None if mine["cuda_rng"] is None else mine["cuda_rng"].clone(),
    }
