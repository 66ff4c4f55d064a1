"""The training loop: one run's objects, its epochs, its steps, and its ``last.pt``.

:func:`hgloc.training.train.train` checks the configuration and the data, builds the model, the
loss, the optimiser and the schedule, and hands them to a :class:`Run`; this module does
the rest: each epoch's seeded loader (:func:`epoch_loader`), the steps (:meth:`Run.step`:
augment, forward under autocast, float32 loss, backward, optimiser step), the divergence
checks without a sync per step (:mod:`hgloc.training.divergence`), the checkpoints
(``last.pt`` by time or epoch count, ``final.pt`` at the end of the schedule, ``best.pt``
on validation; the policy is :mod:`hgloc.training.checkpoints`) and preemption: a stop
signal is taken after a whole step and leaves a ``last.pt`` that records the position inside
the epoch (:func:`hgloc.training.checkpoints.read_position` continues it exactly).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler
from tqdm.auto import tqdm

from hgloc.core.errors import FolderBusyError, HglocError, Preempted
from hgloc.core.locks import folder_lock
from hgloc.core.progress import progress as progress_bar
from hgloc.data.novel_views import NovelViews
from hgloc.training import signals
from hgloc.training.checkpoints import Checkpoints, Stop, Trained, stop_position
from hgloc.training.command import resume_command
from hgloc.training.config import TrainConfig
from hgloc.training.distributed import DistInfo, agreed, all_reduce_sum, average_gradients
from hgloc.training.divergence import CHECK_EVERY, check_weights, grad_norm, raise_if_diverged
from hgloc.training.precision import autocast
from hgloc.training.runfolder import END_OF_SCHEDULE, epoch_line, log_scalars
from hgloc.training.validation import Evaluator

__all__ = [
    "STOP_CHECK_EVERY",
    "Preemption",
    "Run",
    "RunData",
    "epoch_loader",
    "epoch_seed",
    "views_generator",
    "run_lock",
    "train_epoch",
]

#: Steps between the stop checks under torchrun (an all-reduce of one value; one process
#: checks its own flag after every step).
STOP_CHECK_EVERY = CHECK_EVERY


def epoch_seed(config: TrainConfig, epoch: int, rank: int) -> int:
    """Return the seed of one rank's epoch, a function of ``(seed, epoch, rank)`` alone.

    Every source of randomness in an epoch (shuffling, crops, dropout) derives from it, so
    resuming at an epoch boundary reproduces a straight run.

    Args:
        config: the run's configuration (its ``--seed``).
        epoch: the epoch (1-based).
        rank: the process's global rank (0 in a single process).

    Returns:
        A non-negative int below ``2**63``.
    """
    return (config.seed * 1_000_003 + epoch * 7919 + rank * 104_729) % (2**63)


def views_generator(config: TrainConfig, epoch: int, rank: int, step: int) -> torch.Generator:
    """The CPU generator of step ``step``'s novel-view motions.

    It is seeded from ``(seed, epoch, rank, step)`` alone, so that a run resumed mid-epoch
    draws the motions of a straight one.

    Args:
        config: the run's configuration (its ``--seed``).
        epoch: the epoch (1-based).
        rank: the process's global rank.
        step: the step within the epoch (1-based).
    """
    seed = (epoch_seed(config, epoch, rank) * 1_000_033 + step * 2_654_435_761 + 1) % (2**63)
    return torch.Generator().manual_seed(seed)


class _Skip(torch.utils.data.Sampler):
    """The indices of ``sampler`` after its first ``skip``: an epoch resumed mid-way."""

    def __init__(self, sampler, skip: int):
        self.sampler, self.skip = sampler, skip

    def __iter__(self):
        return itertools.islice(iter(self.sampler), self.skip, None)

    def __len__(self) -> int:
        return max(0, len(self.sampler) - self.skip)


def epoch_loader(
    ds, config: TrainConfig, d: DistInfo, epoch: int, device: torch.device, skip: int = 0
) -> DataLoader:
    """The epoch's loader of this rank's batches, shuffled with a seed of the epoch.

    Each rank gets batches of ``batch_size // world`` frames; the last, incomplete batch is
    dropped unless it is the only one (a batch of one frame would break BatchNorm).

    Args:
        ds: the training frames (a :class:`~hgloc.data.ShardDataset` or a ``Subset`` of one).
        config: the run's configuration (batch size, seed, loader workers).
        d: this process's rank and the world size (a ``DistributedSampler`` under torchrun).
        epoch: the epoch (1-based), which seeds the shuffle.
        device: the training device; batches are pinned in memory for CUDA.
        skip: batches of this epoch already trained (a mid-epoch resume): the shuffle is
            seeded, so the rest of the epoch comes in the order an uninterrupted run sees it.
    """
    per_rank = config.batch_size // d.world
    if d.world > 1:
        sampler = DistributedSampler(
            ds, num_replicas=d.world, rank=d.rank, shuffle=True, seed=config.seed
        )
        sampler.set_epoch(epoch)
    else:
        g = torch.Generator().manual_seed(epoch_seed(config, epoch, 0))
        sampler = RandomSampler(ds, generator=g)
    if skip:
        sampler = _Skip(sampler, skip * per_rank)
    return DataLoader(
        ds,
        batch_size=per_rank,
        sampler=sampler,
        num_workers=config.workers,
        # A last batch of one frame would break BatchNorm's training statistics.
        drop_last=len(ds) // d.world > per_rank,
        pin_memory=device.type == "cuda",
        persistent_workers=False,
        # Workers leave SIGTERM/SIGINT to the trainer, which finishes its step first.
        worker_init_fn=signals.ignore_stop_signals if config.workers > 0 else None,
    )


@contextlib.contextmanager
def run_lock(out: Path):
    """Hold the run folder's lock: two trainings never write one folder.

    Where the folder cannot be locked (a file system without ``flock``), a warning is given
    and the training goes on without the lock.

    Args:
        out: the run folder.

    Raises:
        FolderBusyError: another process holds the lock (trains into ``out``).
    """
    try:
        lock = folder_lock(out, doing="trained", hint="wait for it or use another --out")
        lock.__enter__()
    except FolderBusyError:
        raise
    except HglocError as err:  # e.g. a file system without flock: train all the same
        warnings.warn(f"training without a folder lock: {err}", stacklevel=3)
        yield
        return
    try:
        yield
    finally:
        lock.__exit__(None, None, None)


@dataclass
class RunData:
    """What a run trains and validates on."""

    train_ds: object
    augment: torch.nn.Module  # the uint8 batch to the network's input (crop, jitter, normalise)
    evaluator: Evaluator
    views: NovelViews | None = None  # --novel-views: part of each batch warped, else None


@dataclass
class Preemption:
    """A run's stop state: the signals it heeds, and a restored position inside an epoch."""

    stop: signals.StopSignals
    position: dict | None = None  # restored mid-epoch position, until that epoch runs


@dataclass(kw_only=True)
class Run:
    """One training run's objects, and what happens in each of its epochs."""

    config: TrainConfig
    d: DistInfo
    device: torch.device
    precision: str
    trained: Trained  # model, loss, optimiser, schedule
    data: RunData
    files: Checkpoints  # the run folder's checkpoints and their bookkeeping
    preemption: Preemption
    writer: object = None  # TensorBoard's, or None

    def step(self, image: torch.Tensor, q_true: torch.Tensor, t_true: torch.Tensor):
        """One optimisation step on a uint8 batch already on the device.

        Augment, forward under autocast, the loss in float32 (the quaternion normalisation
        inside it too), backward, gradient averaging under torchrun, optimiser step.

        Args:
            image: this rank's uint8 batch ``(B, 3, H, W)``, before the crop and
                normalisation.
            q_true: ``(B, 4)`` label quaternions (camera-to-world, w first).
            t_true: ``(B, 3)`` label camera centres (the scene's units, metres for most).

        Returns:
            ``(values, norm)`` on the device, unsynchronised: ``values`` = (loss, loss_t,
            loss_q), ``(3,)``, and the gradient norm, for the divergence check.
        """
        tr = self.trained
        x = self.data.augment(image)
        if self.device.type == "cuda":
            x = x.contiguous(memory_format=torch.channels_last)
        with autocast(self.device, self.precision):
            q_pred, t_pred = tr.net(x)
        loss, parts = tr.loss_fn(q_pred.float(), t_pred.float(), q_true, t_true)
        tr.opt.zero_grad(set_to_none=True)
        loss.backward()
        if self.d.world > 1:
            average_gradients(tr.loss_fn)
        values = torch.stack([loss.detach(), parts["loss_t"].detach(), parts["loss_q"].detach()])
        norm = grad_norm(tr.params).to(self.device)
        tr.opt.step()
        return values, norm

    def save(self, name: str, epoch: int, selected_on: str) -> None:
        """Write the lean checkpoint ``name`` (``final.pt``, ``best.pt``): weights, no optimiser.

        Args:
            name: the file name in the run folder.
            epoch: the number of epochs completed.
            selected_on: why it is written: ``"end of schedule"`` or ``"validation: ..."``.
        """
        self.files.write(name, self.trained, self.config, epoch, selected_on)

    def save_last(self, done: int, stopped: Stop | None = None) -> None:
        """Write ``last.pt`` after ``done`` whole epochs, and ``stopped.step`` more steps.

        Rank 0 writes; with ``stopped`` under torchrun every rank must call it (each rank's
        RNG states and loss sums are gathered), and every rank waits for the write.

        Args:
            done: the number of whole epochs completed.
            stopped: where the next epoch stopped (its position is recorded); None: at an
                epoch's end.
        """
        c, d, tr = self.config, self.d, self.trained
        position = None
        if stopped is not None:
            position = stop_position(done, stopped, c, d, self.device)
        if d.main:
            self.files.write(
                "last.pt",
                tr,
                c,
                done,
                END_OF_SCHEDULE,
                optimizer=tr.opt,
                scheduler=tr.sched,
                loss_fn=tr.loss_fn,
                extra=None if position is None else {"position": position},
            )
            self.files.saved_at = time.monotonic()
        self.files.saved = (done, stopped.step if stopped is not None else 0)

    def preempt(self, done: int, stopped: Stop | None = None) -> None:
        """Write ``last.pt`` (unless it holds this state already) and raise Preempted.

        Under torchrun every rank calls it, and none returns before rank 0 has written.

        Args:
            done: the number of whole epochs completed.
            stopped: where the next epoch stopped; None: at an epoch's end (or before the
                first step of a restored mid-epoch position).

        Raises:
            Preempted: always, with where the run stopped and the command that resumes it.
        """
        c, d = self.config, self.d
        pending = self.preemption.position  # restored, its epoch not started: still there
        if stopped is not None:
            self.save_last(done, stopped)
        elif pending is None and self.files.saved != (done, 0):
            self.save_last(done)
        if d.world > 1:
            torch.distributed.barrier()  # no rank exits while rank 0 writes
        if stopped is not None or pending is not None:
            step, steps = (
                (stopped.step, stopped.steps) if stopped else (pending["step"], pending["steps"])
            )
            where = f"at epoch {done + 1}, step {step}/{steps}"
        else:
            where = f"after epoch {done} of {c.epochs}"
        stop = self.preemption.stop
        signal = stop.name if stop.requested else "a signal to another process"
        raise Preempted(
            f"stopped by {signal} {where}; {self.files.out / 'last.pt'} holds that state. "
            f"Resume with:\n  {resume_command(c, d.world)}"
        )

    def epoch(self, epoch: int) -> None:
        """Train epoch ``epoch``, then validate, log and write what is due.

        A restored mid-epoch position of this epoch is continued; after the epoch the weights
        are checked, the schedule steps, rank 0 validates (``best.pt`` on a better score),
        appends to ``metrics.jsonl`` and writes ``last.pt`` (when due) and ``final.pt``
        (after the last epoch).

        Args:
            epoch: the epoch (1-based, at most ``config.epochs``).

        Raises:
            DivergenceError: a non-finite loss, gradient or weight.
            Preempted: a stop signal, after ``last.pt`` was written.
        """
        c, d, model, out = self.config, self.d, self.trained.model, self.files.out
        torch.manual_seed(epoch_seed(c, epoch, d.rank))
        position = self.preemption.position
        resume = position if position and position["epoch"] == epoch else None
        self.preemption.position = None
        loader = epoch_loader(
            self.data.train_ds, c, d, epoch, self.device, skip=resume["step"] if resume else 0
        )
        try:
            record = train_epoch(self, loader, epoch, resume)
        except Stop as stopped:
            check_weights(model, out, epoch)
            self.preempt(epoch - 1, stopped)
        check_weights(model, out, epoch)
        self.trained.sched.step()
        if self.data.evaluator.due(epoch):
            if d.main:
                record.update(self.data.evaluator(model, self.device))
                if self.files.improved(c, record, epoch):
                    self.save("best.pt", epoch, f"validation: {self.files.validation}")
            if d.world > 1:
                torch.distributed.barrier()  # the other ranks wait while rank 0 evaluates
        if d.main:
            tqdm.write(epoch_line(record, c.epochs))
            with open(out / "metrics.jsonl", "a") as f:
                f.write(json.dumps(record) + "\n")
            if self.files.due(c, epoch):
                self.save_last(epoch)
            if epoch == c.epochs:
                self.save("final.pt", epoch, END_OF_SCHEDULE)
            if self.writer is not None:
                log_scalars(self.writer, record, epoch)
        if epoch < c.epochs and agreed(self.preemption.stop, d, self.device):
            self.preempt(epoch)  # a signal during the epoch's last step, evaluation or writes

    def close(self) -> None:
        """Close the TensorBoard writer, if any."""
        if self.writer is not None:
            self.writer.close()


def _restore_rng(resume: dict, device: torch.device) -> None:
    torch.set_rng_state(resume["cpu_rng"])
    if resume["cuda_rng"] is not None and device.type == "cuda":
        torch.cuda.set_rng_state(resume["cuda_rng"], device)


def _first_bad(first_bad: torch.Tensor, step: int, values: torch.Tensor, norm: torch.Tensor):
    """``first_bad`` (step, loss parts, norm), or this step's if it is the first non-finite one."""
    device = first_bad.device
    bad = ~(torch.isfinite(values).all() & torch.isfinite(norm))
    now = torch.cat(
        [
            torch.tensor([step], dtype=torch.float64, device=device),
            values.double(),
            norm.double().reshape(1),
        ]
    )
    return torch.where(bad & first_bad[0].isnan(), now, first_bad)


def _epoch_record(run: Run, epoch: int, sums: torch.Tensor, seen: int, elapsed: float) -> dict:
    """The epoch's ``metrics.jsonl`` record: means over all ranks' frames, not rank 0's alone."""
    loss_fn = run.trained.loss_fn
    totals = all_reduce_sum(torch.cat([sums, sums.new_tensor([seen])]), run.d).tolist()
    frames = max(totals[3], 1)
    record = {"epoch": epoch, "lr": run.trained.opt.param_groups[0]["lr"], "time_s": elapsed}
    record.update({k: v / frames for k, v in zip(("loss", "loss_t", "loss_q"), totals)})
    record["images_per_s"] = totals[3] / elapsed if elapsed > 0 else 0.0
    if hasattr(loss_fn, "s_t"):
        record["s_t"], record["s_q"] = float(loss_fn.s_t.detach()), float(loss_fn.s_q.detach())
    return record


def train_epoch(run: Run, loader: DataLoader, epoch: int, resume: dict | None = None) -> dict:
    """Run the steps of one epoch and return its ``metrics.jsonl`` record (no validation).

    Args:
        run: the run (model, optimiser, data, stop signals).
        loader: the epoch's loader (:func:`epoch_loader`, past the ``resume`` steps).
        epoch: the epoch (1-based).
        resume: the restored mid-epoch position of this epoch
            (:func:`~hgloc.training.checkpoints.read_position`): its steps count as done and
            its loss sums, elapsed time and RNG states are continued; None from the start.

    Returns:
        ``{epoch, lr, time_s, loss, loss_t, loss_q, images_per_s}`` (and ``s_t``, ``s_q``
        with the learned loss), the losses averaged over every rank's frames.

    Raises:
        Stop: a stop signal was agreed after a step before the epoch's last.
        DivergenceError: a non-finite loss or gradient (checked every
            :data:`~hgloc.training.divergence.CHECK_EVERY` steps and at the end).
    """
    device, config, d = run.device, run.config, run.d
    run.trained.net.train()
    first_bad = torch.full((5,), math.nan, dtype=torch.float64, device=device)  # step, parts, norm
    done = resume["step"] if resume else 0  # steps of this epoch trained before a resume
    steps = done + len(loader)
    if resume:  # loss, loss_t, loss_q (x frames) and frames so far this epoch
        sums, seen, before = resume["sums"].to(device), resume["seen"], resume["elapsed"]
    else:
        sums, seen, before = torch.zeros(3, dtype=torch.float64, device=device), 0, 0.0
    t0 = time.perf_counter()
    batches = iter(loader)  # (starting the loader draws from the global RNG: restore after)
    if resume:
        _restore_rng(resume, device)
    bar = progress_bar(
        batches,
        total=steps,
        initial=done,
        desc=f"epoch {epoch}/{config.epochs}",
        mode=config.progress if d.main else "off",  # no bar when stderr is not a terminal
        leave=False,
        unit="batch",
    )
    with contextlib.closing(bar):
        for step, batch in enumerate(bar, done + 1):
            image = batch["image"].to(device, non_blocking=True)
            q_true = batch["q"].to(device, non_blocking=True)
            t_true = batch["t"].to(device, non_blocking=True)
            if run.data.views is not None:  # before the crop/normalise of run.step
                gen = views_generator(config, epoch, d.rank, step)
                depth = batch["depth"].to(device, non_blocking=True)
                image, q_true, t_true, _ = run.data.views(image, depth, q_true, t_true, gen)
            values, norm = run.step(image, q_true, t_true)
            # Tracked on the device (no sync per step); checked every CHECK_EVERY steps, and
            # always before anything is saved. Weights updated from a bad step are never saved.
            first_bad = _first_bad(first_bad, step, values, norm)
            n = image.shape[0]
            seen += n
            sums += values.double() * n
            if step % CHECK_EVERY == 0:
                raise_if_diverged(first_bad, config, epoch, steps)
                bar.set_postfix(
                    loss=f"{sums[0].item() / seen:.4f}",
                    img_s=f"{seen * d.world / (before + time.perf_counter() - t0):.1f}",
                )
            # A stop is taken after a whole step; the epoch's last step ends the epoch first.
            check = d.world == 1 or step % STOP_CHECK_EVERY == 0
            if step < steps and check and agreed(run.preemption.stop, d, device):
                raise_if_diverged(first_bad, config, epoch, steps)
                raise Stop(step, steps, sums, seen, before + time.perf_counter() - t0)
    raise_if_diverged(first_bad, config, epoch, steps)
    return _epoch_record(run, epoch, sums, seen, before + time.perf_counter() - t0)
