"""Per-scene training on prepared shards, with the paper's schedule, checkpoints, resume and DDP.

``train(TrainConfig(...)) -> Path`` is the library entry point; ``hgloc train`` parses
arguments into a :class:`TrainConfig` and calls it. Under ``torchrun`` (``WORLD_SIZE > 1``)
the same function runs DistributedDataParallel: gloo on CPU, NCCL on CUDA.

The protocol (docs/training.md): the result of a run is the end of its schedule,
``final.pt`` (lean) and ``last.pt`` (resumable). Nothing is chosen on the test split:
``--monitor-test`` records test errors under ``test`` for curves only. With a validation
split held out of the training frames (``--val auto|seq-N``), ``best.pt`` is the
checkpoint with the best validation score (see :func:`validation_score`).

Outputs in the run folder: ``config.json`` (everything needed to rerun), ``metrics.jsonl``
(one record per epoch), ``last.pt`` (weights + optimiser/scheduler/RNG state: at most every
``--save-every-min`` minutes, every ``--save-every`` epochs, at the end, and when a signal
stops the run), ``final.pt`` (weights at the end of the schedule) and, with validation,
``best.pt``.

Checkpoint policy and preemption (docs/training.md): writing the paper model's 2.76 GB
``last.pt`` takes seconds, an epoch of a small scene on a GPU about as long, so ``last.pt``
is written by time, not every epoch. SIGTERM/SIGINT finish the current step and write a
``last.pt`` that records the position inside the epoch (step, per-rank RNG states, the
epoch's running loss sums); ``--resume`` skips the batches already trained (the epoch's
shuffle is seeded) and continues with the weights of an uninterrupted run
(:mod:`hgloc.preempt`, exit code 75).
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler, Subset
from tqdm.auto import tqdm

from hgloc import __version__, preempt
from hgloc.checkpoint import (
    atomic_save,
    make_checkpoint,
    restore_training_state,
    save_run_checkpoint,
)
from hgloc.cliargs import option, parse_ints, parse_size
from hgloc.data.augment import TrainAugment
from hgloc.data.shards import ShardDataset
from hgloc.data.splits import Holdout, holdout, parse_val
from hgloc.distributed import (
    DistInfo,
    all_reduce_sum,
    average_gradients,
    init_distributed,
    shutdown,
)
from hgloc.divergence import CHECK_EVERY, check_weights, grad_norm, raise_if_diverged
from hgloc.errors import CheckpointError, FolderBusyError, HglocError, Preempted
from hgloc.losses import LOSSES, build_loss
from hgloc.models import build_model
from hgloc.paper import DEFAULT_BETA, default_beta
from hgloc.precision import PRECISIONS, autocast, precision_context, resolve_precision
from hgloc.runlog import (
    END_OF_SCHEDULE,
    RUN_FILES,
    check_out,
    epoch_line,
    log_scalars,
    read_metrics,
    remove_run,
    tensorboard,
)
from hgloc.utils import DEVICES, atomic_write, folder_lock, remove_stale_temps, resolve_device
from hgloc.utils import progress as progress_bar
from hgloc.validation import Evaluator, validation_score

__all__ = [
    "DEFAULT_BETA",
    "RUN_FILES",
    "TrainConfig",
    "default_beta",
    "train",
    "validation_score",
]


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs; saved as ``RUN/config.json``; ``hgloc train``'s options.

    Defaults are the paper's: Adam (0.9, 0.99), weight decay 1e-5, batch 40, lr 1e-3 for
    50 epochs, 1e-4 for 40 and 1e-5 for 30 (milestones at 50/120 and 90/120 of ``epochs``
    unless given), dropout 0.5, random 224x224 crops. ``val`` holds frames out of the
    training split (``none``, ``auto``, ``seq-N[,seq-M]``, see :mod:`hgloc.data.splits`);
    ``monitor_test`` records test-split errors every ``eval_every`` epochs, for curves only.
    Each field's help text is its ``--help`` line (:mod:`hgloc.cliargs`).
    """

    data: str = option(help="folder written by 'hgloc prepare'")
    scene: str = option(help="scene name inside --data")
    out: str = option(
        help="run folder for config.json, metrics.jsonl, last.pt, final.pt (and best.pt with --val)"
    )
    model: str = option("hourglasssum-pose", help="model preset (see 'hgloc models')")
    model_options: dict = option(
        default_factory=dict, cli=False, help="preset options (the CLI: --fusion, --head, ...)"
    )
    epochs: int = option(120, help="epochs (the paper: 50 + 40 + 30)")
    milestones: tuple[int, ...] | None = option(
        None,
        parse=parse_ints,
        help="epochs at which lr drops 10x (default: 50/120 and 90/120 of --epochs)",
    )
    lr: float = option(1e-3, help="initial learning rate (Adam, betas 0.9/0.99)")
    lr_gamma: float = option(0.1, cli=False, help="lr factor at each milestone")
    weight_decay: float = option(1e-5, help="Adam weight decay")
    batch_size: int = option(40, help="global batch size, split across torchrun processes")
    beta: float | None = option(
        None, help="orientation weight of the loss (default: per scene, see docs/training.md)"
    )
    loss: str = option(
        "beta", choices=LOSSES, help="fixed-beta loss or learned homoscedastic weighting"
    )
    encoder_weights: str | None = option(
        "imagenet", help="imagenet (torchvision cache), none (random init), or a state-dict FILE"
    )
    crop_size: tuple[int, int] = option(
        (224, 224), parse=parse_size, help="training/eval crop, N or HxW"
    )
    jitter: float | None = option(
        None, help="colour-jitter strength (default: off, as in the paper)"
    )
    device: str = option("auto", choices=DEVICES, help="training device")
    precision: str = option(
        "auto",
        choices=PRECISIONS,
        help="auto = bf16 autocast on GPUs with native bf16, else fp32; tf32 = fp32 storage "
        "with TF32 tensor-core math (CUDA); the pose outputs and the loss are fp32 always",
    )
    workers: int = option(4, help="DataLoader worker processes")
    in_memory: bool = option(False, help="load the shards into RAM")
    seed: int = option(0, help="random seed")
    val: str = option(
        "none",
        help="validation frames held out of the training split, for best.pt: none, auto (one "
        "whole sequence if the scene has 3+, else the last 15%% of each), or seq-N[,seq-M]",
    )
    monitor_test: bool = option(
        False,
        help="also record test-split errors every --eval-every epochs (curves only: never "
        "used to choose anything)",
    )
    eval_every: int = option(
        10,
        help="evaluate the --val frames (and with --monitor-test the test split) every N "
        "epochs and at the end; 0 = only at the end",
    )
    save_every_min: float = option(
        10.0,
        help="write the resumable last.pt at the end of the first epoch ending N minutes or "
        "more after the previous write (0 = every epoch), and always at the end of the run "
        "and when SIGTERM/SIGINT stops it (see docs/training.md)",
    )
    save_every: int = option(
        0, help="also write last.pt every N epochs (0 = by --save-every-min only)"
    )
    compile: bool = option(
        False,
        help="torch.compile the model; off by default: every run compiles anew, which a small "
        "scene's few-minute run may not repay, and CPU needs a C++ compiler (docs/training.md)",
    )
    resume: bool = option(False, help="continue from OUT/last.pt")
    overwrite: bool = option(False, help="replace the run already in OUT (deletes its files)")
    progress: bool = option(True, help="hide progress bars")

    def resolved_milestones(self) -> tuple[int, ...]:
        """Return the lr milestones: given ones, or the paper's 50/90 of 120 scaled to ``epochs``."""
        if self.milestones is not None:
            return tuple(int(m) for m in self.milestones)
        # At least 1: MultiStepLR applies a milestone of 0 before the first epoch.
        return (max(1, round(self.epochs * 50 / 120)), max(1, round(self.epochs * 90 / 120)))

    def resolved_beta(self) -> float:
        return float(self.beta) if self.beta is not None else default_beta(self.scene)


def train(config: TrainConfig) -> Path:
    """Train one model on one scene; return the run folder.

    Raises:
        HglocError: bad configuration, missing data, an existing run folder without
            ``resume``/``overwrite``, or a ``--resume`` without a usable ``last.pt``.
        DivergenceError: a non-finite loss or gradient; no checkpoint holds those weights.
        Preempted: SIGTERM or SIGINT stopped the run after the current step; ``last.pt``
            holds its exact position and the message the command that resumes it.
    """
    out = Path(config.out)
    # A second signal exits at once; files are renamed into place only when complete, so
    # removing this process's temporary files leaves the previous last.pt intact.
    with preempt.StopSignals(on_second=lambda: preempt.remove_own_temps(out)) as stop:
        d = init_distributed(resolve_device(config.device))
        try:
            return _train(config, d, stop)
        finally:
            shutdown(d)


def _check_config(config: TrainConfig, world: int) -> None:
    if config.epochs < 1:
        raise HglocError(f"--epochs must be at least 1, got {config.epochs}")
    if config.batch_size < 1 or config.batch_size % world:
        raise HglocError(
            f"--batch-size {config.batch_size} must be a positive multiple of the "
            f"number of processes ({world}): it is the global batch, split across ranks"
        )
    if config.batch_size // world < 2:
        raise HglocError(
            f"--batch-size {config.batch_size} gives {config.batch_size // world} frame(s) per "
            "process: BatchNorm needs at least 2"
        )
    if config.loss not in LOSSES:
        raise HglocError(f"unknown loss {config.loss!r}: expected {', '.join(LOSSES)}")
    if not config.resolved_beta() > 0:
        raise HglocError(f"--beta must be positive, got {config.beta}")
    if config.eval_every < 0:
        raise HglocError(
            f"--eval-every must be 0 (only at the end) or more, got {config.eval_every}"
        )
    if not config.save_every_min >= 0 or config.save_every < 0:
        raise HglocError(
            f"--save-every-min ({config.save_every_min}) and --save-every ({config.save_every}) "
            "must be 0 or more"
        )
    if config.resume and config.overwrite:
        raise HglocError(
            "--resume and --overwrite exclude each other: continue a run, or replace it"
        )
    parse_val(config.val)


def _check_data(config: TrainConfig, sizes: dict, image_size: tuple[int, int], world: int) -> None:
    where = f"{config.data}/{config.scene}"
    for split in ("train", "test"):
        if sizes[split] == 0:
            raise HglocError(
                f"{where}: the {split} split has no frames (were they all skipped by prepare?)"
            )
    per_rank = sizes["train"] // world
    if per_rank < 2:
        raise HglocError(
            f"{where}: {sizes['train']} training frame(s) for {world} process(es): BatchNorm "
            "needs batches of at least 2 frames per process"
        )
    h, w = image_size
    ch, cw = config.crop_size
    if ch > h or cw > w:
        raise HglocError(
            f"--crop-size {ch}x{cw} is larger than the prepared images of {where} ({h}x{w}): "
            "prepare with a larger --image-size or crop smaller"
        )


def _epoch_seed(config: TrainConfig, epoch: int, rank: int) -> int:
    # Every source of randomness in an epoch (shuffling, crops, dropout) derives from
    # (seed, epoch, rank), so resuming at an epoch boundary reproduces a straight run.
    return (config.seed * 1_000_003 + epoch * 7919 + rank * 104_729) % (2**63)


class _Skip(torch.utils.data.Sampler):
    """The indices of ``sampler`` after its first ``skip``: an epoch resumed mid-way."""

    def __init__(self, sampler, skip: int):
        self.sampler, self.skip = sampler, skip

    def __iter__(self):
        return itertools.islice(iter(self.sampler), self.skip, None)

    def __len__(self) -> int:
        return max(0, len(self.sampler) - self.skip)


def _loader(
    ds, config: TrainConfig, d: DistInfo, epoch: int, device: torch.device, skip: int = 0
) -> DataLoader:
    """The epoch's loader; ``skip``: batches already trained (the shuffle is seeded, so the
    rest of the epoch comes in the order an uninterrupted run sees it)."""
    per_rank = config.batch_size // d.world
    if d.world > 1:
        sampler = DistributedSampler(
            ds, num_replicas=d.world, rank=d.rank, shuffle=True, seed=config.seed
        )
        sampler.set_epoch(epoch)
    else:
        g = torch.Generator().manual_seed(_epoch_seed(config, epoch, 0))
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
        worker_init_fn=preempt.ignore_stop_signals if config.workers > 0 else None,
    )


def _resolve_beta(config: TrainConfig, manifest: dict) -> tuple[TrainConfig, str]:
    """Return the config with its beta fixed, and where that beta came from.

    Given: as given. 7-Scenes: the per-scene default derived from the paper's errors
    (:data:`hgloc.paper.DEFAULT_BETA`). Other data: the manifest's ``default_beta``, derived
    by ``hgloc prepare`` from the training set's own spread (docs/data-format.md).
    """
    if config.beta is not None:
        return config, "--beta"
    if manifest.get("dataset", "7scenes") == "7scenes":
        return config, "hgloc.paper.DEFAULT_BETA (balanced at the paper's errors)"
    beta = float(manifest.get("default_beta", 3.0))
    return dataclasses.replace(config, beta=beta), "manifest default_beta (training-set spread)"


def _full_config(
    config, model, d: DistInfo, device, precision: str, split: Holdout, *, beta_source: str
) -> dict:
    return {
        **dataclasses.asdict(config),
        "beta": config.resolved_beta(),
        "beta_source": beta_source,
        "milestones": list(config.resolved_milestones()),
        "model_config": model.config,
        "world_size": d.world,
        "batch_per_rank": config.batch_size // d.world,
        "device_resolved": str(device),
        "precision_resolved": precision,
        "validation": split.description or None,
        "hgloc_version": __version__,
        "torch_version": str(torch.__version__),
    }


def _build(config: TrainConfig, device: torch.device):
    torch.manual_seed(config.seed)  # model initialisation is identical on every rank
    try:
        model = build_model(
            config.model,
            weights=config.encoder_weights,
            input_size=tuple(config.crop_size),
            **config.model_options,
        ).to(device)
    except ValueError as err:  # unknown preset or option, bad sizes: a usage problem
        raise HglocError(f"cannot build model {config.model!r}: {err}") from None
    if device.type == "cuda":
        model = model.to(memory_format=torch.channels_last)  # before the optimiser sees it
    loss_fn = build_loss(config.loss, config.resolved_beta()).to(device)
    # The fused kernel is ~5x faster than the default on CPU (measured: 19 vs 94 ms per step
    # for 26M parameters) and is the fast path on CUDA too.
    opt = torch.optim.Adam(
        list(model.parameters()) + list(loss_fn.parameters()),
        lr=config.lr, betas=(0.9, 0.99), weight_decay=config.weight_decay, fused=True,
    )  # fmt: skip
    sched = torch.optim.lr_scheduler.MultiStepLR(
        opt, list(config.resolved_milestones()), config.lr_gamma
    )
    return model, loss_fn, opt, sched


def _train(config: TrainConfig, d: DistInfo, stop: preempt.StopSignals) -> Path:
    _check_config(config, d.world)
    out = Path(config.out)
    check_out(out, config)
    if resolve_device(config.device) == "cuda":
        torch.cuda.set_device(d.local_rank)
        device = torch.device("cuda", d.local_rank)
    else:
        device = torch.device("cpu")
    full_train = ShardDataset(config.data, config.scene, "train", in_memory=config.in_memory)
    test_ds = ShardDataset(config.data, config.scene, "test")
    split = holdout(*full_train.frame_ids(), config.val, where=f"{config.data}/{config.scene}")
    train_ds = Subset(full_train, split.train.tolist()) if split.enabled else full_train
    sizes = {"train": len(train_ds), "test": len(test_ds)}
    _check_data(config, sizes, full_train.image_size, d.world)
    precision = resolve_precision(device, config.precision)
    config, beta_source = _resolve_beta(config, full_train.manifest)
    model, loss_fn, opt, sched = _build(config, device)
    stats = {
        "mean": list(full_train.mean),
        "std": list(full_train.std),
        "image_size": min(full_train.image_size),
    }
    augment = TrainAugment(
        tuple(config.crop_size), full_train.mean, full_train.std, jitter=config.jitter
    ).to(device)
    evaluator = Evaluator(config, full_train, test_ds, split)

    start, best, position = 1, math.inf, None
    if config.resume:
        start, best = restore_training_state(out / "last.pt", model, loss_fn, opt, sched, config)
        position = _read_position(out / "last.pt", config, d)
    # Round-trip through JSON so checkpoints hold plain types only (weights_only loading).
    full = json.loads(
        json.dumps(
            _full_config(config, model, d, device, precision, split, beta_source=beta_source),
            default=str,
        )
    )
    net = (
        torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
        if d.world > 1
        else model
    )
    if config.compile:
        net = torch.compile(net)
    run = _Run(
        config=config, d=d, device=device, precision=precision, out=out, net=net, model=model,
        loss_fn=loss_fn, opt=opt, sched=sched, augment=augment, evaluator=evaluator,
        train_ds=train_ds, full_config=full, stats=stats, validation=split.description,
        best=best, stop=stop, position=position,
        saved=(start - 1, position["step"] if position else 0) if config.resume else None,
    )  # fmt: skip
    with contextlib.ExitStack() as stack:
        if d.main:
            stack.enter_context(_run_lock(out))
            if config.overwrite:
                remove_run(out)
            remove_stale_temps(out)  # what a killed run of this folder left
            config_text = json.dumps(full, indent=2, default=str) + "\n"
            atomic_write(out / "config.json", lambda p: p.write_text(config_text))
            kept = read_metrics(out / "metrics.jsonl", start - 1) if config.resume else []
            kept_text = "".join(line + "\n" for line in kept)
            atomic_write(out / "metrics.jsonl", lambda p: p.write_text(kept_text))
            run.writer = tensorboard(out)
            stack.callback(run.close)
        with precision_context(device, precision):
            run.saved_at = time.monotonic()
            if preempt.agreed(stop, d, device):  # a signal while the run was being set up
                run.preempt(start - 1)
            for epoch in range(start, config.epochs + 1):
                run.epoch(epoch)
    return out


def _read_position(path: Path, config: TrainConfig, d: DistInfo) -> dict | None:
    """Return this rank's mid-epoch position stored in ``last.pt`` (None at an epoch end).

    Raises:
        CheckpointError: the position cannot be continued exactly with this configuration.
    """
    # mmap: only the small position is read; the weights were loaded already.
    pos = torch.load(path, map_location="cpu", weights_only=True, mmap=True).get("position")
    if pos is None:
        return None
    words = {"world": "{} process(es)", "batch_size": "--batch-size {}", "seed": "--seed {}"}
    need = {"world": d.world, "batch_size": config.batch_size, "seed": config.seed}
    for key, value in need.items():
        if pos[key] != value:
            raise CheckpointError(
                f"--resume: {path} stopped in the middle of epoch {pos['epoch']} (step "
                f"{pos['step']}/{pos['steps']}) of a run with {words[key].format(pos[key])}; "
                f"continuing it exactly needs the same, not {words[key].format(value)}"
            )
    mine = pos["ranks"][d.rank]
    return {
        **{k: pos[k] for k in ("epoch", "step", "steps", "elapsed")},
        "seen": int(mine["seen"]),
        "sums": mine["sums"].clone(),
        "cpu_rng": mine["cpu_rng"].clone(),
        "cuda_rng": None if mine["cuda_rng"] is None else mine["cuda_rng"].clone(),
    }


@contextlib.contextmanager
def _run_lock(out: Path):
    """Hold the run folder's lock: two trainings never write one folder."""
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
class _Stop(Exception):
    """Raised inside an epoch when the run is to stop there (after ``step`` of ``steps``)."""

    step: int
    steps: int
    sums: torch.Tensor
    seen: int
    elapsed: float


@dataclass(kw_only=True)
class _Run:
    """One training run's objects, and what happens in each of its epochs."""

    config: TrainConfig
    d: DistInfo
    device: torch.device
    precision: str
    out: Path
    net: torch.nn.Module  # the model, or its DDP wrapper (compiled with --compile)
    model: torch.nn.Module
    loss_fn: torch.nn.Module
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LRScheduler
    augment: torch.nn.Module
    evaluator: Evaluator
    train_ds: object
    full_config: dict
    stats: dict
    validation: str
    best: float
    stop: preempt.StopSignals
    position: dict | None = None  # restored mid-epoch position, until that epoch runs
    saved: tuple[int, int] | None = None  # (epochs done, steps into the next) of last.pt
    saved_at: float = 0.0  # time.monotonic() of the last last.pt write (or of the start)
    writer: object = None

    def save(self, name: str, epoch: int, selected_on: str, resumable: bool) -> None:
        if resumable:
            self.save_last(epoch)
            return
        c = self.config
        save_run_checkpoint(
            self.out / name, self.model, train_config=self.full_config, stats=self.stats,
            crop_size=c.crop_size, scene=c.scene, epoch=epoch, epochs=c.epochs, best=self.best,
            selected_on=selected_on,
        )  # fmt: skip

    def save_last(self, done: int, stopped: _Stop | None = None) -> None:
        """Write ``last.pt`` after ``done`` whole epochs, and ``stopped.step`` more steps.

        Rank 0 writes; with ``stopped`` under torchrun every rank must call it (each rank's
        RNG states and loss sums are gathered), and every rank waits for the write.
        """
        c, d = self.config, self.d
        position = None
        if stopped is not None:
            mine = {
                "cpu_rng": torch.get_rng_state(),
                "cuda_rng": (
                    torch.cuda.get_rng_state(self.device) if self.device.type == "cuda" else None
                ),
                "sums": stopped.sums.detach().cpu(),
                "seen": stopped.seen,
            }
            ranks = [mine]
            if d.world > 1:
                ranks = [None] * d.world
                torch.distributed.all_gather_object(ranks, mine)
            position = {
                "epoch": done + 1, "step": stopped.step, "steps": stopped.steps,
                "elapsed": stopped.elapsed, "world": d.world, "batch_size": c.batch_size,
                "seed": c.seed, "ranks": ranks,
            }  # fmt: skip
        if d.main:
            # What save_run_checkpoint writes for a resumable checkpoint, plus the position.
            ckpt = make_checkpoint(
                self.model, stats=self.stats, crop_size=list(c.crop_size),
                image_size=self.stats["image_size"], scene=c.scene, epoch=done,
                train_config=self.full_config, selected_on=END_OF_SCHEDULE, epochs=c.epochs,
            )  # fmt: skip
            ckpt["best_val_score"] = self.best if math.isfinite(self.best) else None
            ckpt["optimizer"] = self.opt.state_dict()
            ckpt["scheduler"] = self.sched.state_dict()
            ckpt["loss_state"] = self.loss_fn.state_dict()
            ckpt["rng"] = torch.get_rng_state()
            if position is not None:
                ckpt["position"] = position
            atomic_save(ckpt, self.out / "last.pt")
            self.saved_at = time.monotonic()
        self.saved = (done, stopped.step if stopped is not None else 0)

    def _save_due(self, epoch: int) -> bool:
        c = self.config
        if epoch == c.epochs or (c.save_every and epoch % c.save_every == 0):
            return True
        return time.monotonic() - self.saved_at >= c.save_every_min * 60

    def preempt(self, done: int, stopped: _Stop | None = None) -> None:
        """Write ``last.pt`` (unless it holds this state already) and raise Preempted."""
        c, d = self.config, self.d
        pending = self.position  # restored from last.pt, its epoch not started: still there
        if stopped is not None:
            self.save_last(done, stopped)
        elif pending is None and self.saved != (done, 0):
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
        signal = self.stop.name if self.stop.requested else "a signal to another process"
        raise Preempted(
            f"stopped by {signal} {where}; {self.out / 'last.pt'} holds that state. "
            f"Resume with:\n  {preempt.resume_command(c, d.world)}"
        )

    def epoch(self, epoch: int) -> None:
        c, d = self.config, self.d
        torch.manual_seed(_epoch_seed(c, epoch, d.rank))
        resume = self.position if self.position and self.position["epoch"] == epoch else None
        self.position = None
        loader = _loader(
            self.train_ds, c, d, epoch, self.device, skip=resume["step"] if resume else 0
        )
        try:
            record = _train_epoch(self, loader, epoch, resume)
        except _Stop as stopped:
            check_weights(self.model, self.out, epoch)
            self.preempt(epoch - 1, stopped)
        check_weights(self.model, self.out, epoch)
        self.sched.step()
        if self.evaluator.due(epoch):
            if d.main:
                record.update(self.evaluator(self.model, self.device))
                self._maybe_best(record, epoch)
            if d.world > 1:
                torch.distributed.barrier()  # the other ranks wait while rank 0 evaluates
        if d.main:
            tqdm.write(epoch_line(record, c.epochs))
            with open(self.out / "metrics.jsonl", "a") as f:
                f.write(json.dumps(record) + "\n")
            if self._save_due(epoch):
                self.save("last.pt", epoch, END_OF_SCHEDULE, resumable=True)
            if epoch == c.epochs:
                self.save("final.pt", epoch, END_OF_SCHEDULE, resumable=False)
            if self.writer is not None:
                log_scalars(self.writer, record, epoch)
        if epoch < c.epochs and preempt.agreed(self.stop, d, self.device):
            self.preempt(epoch)  # a signal during the epoch's last step, evaluation or writes

    def _maybe_best(self, record: dict, epoch: int) -> None:
        if "val" not in record:
            return
        score = record["val"]["score"]
        # A non-finite score never counts as better, but the last epoch writes a best.pt if
        # no validation produced one, so every validated run has one.
        better = math.isfinite(score) and score < self.best
        last = epoch == self.config.epochs and not (self.out / "best.pt").exists()
        if better or last:
            self.best = score if better else self.best
            self.save("best.pt", epoch, f"validation: {self.validation}", resumable=False)

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


#: Steps between the stop checks under torchrun (an all-reduce of one value; one process
#: checks its own flag after every step).
STOP_CHECK_EVERY = CHECK_EVERY


def _train_epoch(run: _Run, loader: DataLoader, epoch: int, resume: dict | None = None) -> dict:
    net, loss_fn, opt, augment = run.net, run.loss_fn, run.opt, run.augment
    device, config, d, precision = run.device, run.config, run.d, run.precision
    net.train()
    params = [p for g in opt.param_groups for p in g["params"]]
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
        torch.set_rng_state(resume["cpu_rng"])
        if resume["cuda_rng"] is not None and device.type == "cuda":
            torch.cuda.set_rng_state(resume["cuda_rng"], device)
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
            x = augment(image)
            if device.type == "cuda":
                x = x.contiguous(memory_format=torch.channels_last)
            with autocast(device, precision):
                q_pred, t_pred = net(x)
            # Outside autocast: the loss and the quaternion normalisation inside it are float32.
            loss, parts = loss_fn(q_pred.float(), t_pred.float(), q_true, t_true)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if d.world > 1:
                average_gradients(loss_fn)
            # Tracked on the device (no sync per step); checked every CHECK_EVERY steps, and
            # always before anything is saved. Weights updated from a bad step are never saved.
            values = torch.stack(
                [loss.detach(), parts["loss_t"].detach(), parts["loss_q"].detach()]
            )
            norm = grad_norm(params).to(device)
            bad = ~(torch.isfinite(values).all() & torch.isfinite(norm))
            now = torch.cat([torch.tensor([step], dtype=torch.float64, device=device),
                             values.double(), norm.double().reshape(1)])  # fmt: skip
            first_bad = torch.where(bad & first_bad[0].isnan(), now, first_bad)
            opt.step()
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
            if step < steps and check and preempt.agreed(run.stop, d, device):
                raise_if_diverged(first_bad, config, epoch, steps)
                raise _Stop(step, steps, sums, seen, before + time.perf_counter() - t0)
    raise_if_diverged(first_bad, config, epoch, steps)
    elapsed = before + time.perf_counter() - t0
    # Epoch means over all ranks' frames, not rank 0's alone.
    totals = all_reduce_sum(torch.cat([sums, sums.new_tensor([seen])]), d).tolist()
    frames = max(totals[3], 1)
    record = {"epoch": epoch, "lr": opt.param_groups[0]["lr"], "time_s": elapsed}
    record.update({k: v / frames for k, v in zip(("loss", "loss_t", "loss_q"), totals)})
    record["images_per_s"] = totals[3] / elapsed if elapsed > 0 else 0.0
    if hasattr(loss_fn, "s_t"):
        record["s_t"], record["s_q"] = float(loss_fn.s_t), float(loss_fn.s_q)
    return record
