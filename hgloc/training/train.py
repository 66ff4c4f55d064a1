"""Per-scene training on prepared shards, with the paper's schedule, checkpoints, resume and DDP.

``train(TrainConfig(...)) -> Path`` is the library entry point; ``hgloc train`` parses
arguments into a :class:`TrainConfig` and calls it. Under ``torchrun`` (``WORLD_SIZE > 1``)
the same function runs DistributedDataParallel: gloo on CPU, NCCL on CUDA.

The protocol (docs/training.md): the result of a run is the end of its schedule,
``final.pt`` (lean) and ``last.pt`` (resumable). Nothing is chosen on the test split:
``--monitor-test`` records test errors under ``test`` for curves only. With a validation
split held out of the training frames (``--val auto|seq-N``), ``best.pt`` is the
checkpoint with the best validation score (see :func:`hgloc.training.validation.validation_score`).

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
(:mod:`hgloc.training.signals`, exit code 75).

This module checks the configuration and the data and builds the run's objects; the loop
itself (epochs, steps, checkpoints, preemption) is :mod:`hgloc.training.loop`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import time
from pathlib import Path

import torch
from torch.utils.data import Subset

from hgloc import __version__
from hgloc.checkpoint import data_description, restore_training_state
from hgloc.core.atomic import atomic_write, remove_stale_temps
from hgloc.core.devices import resolve_device
from hgloc.core.errors import HglocError
from hgloc.data.augment import TrainAugment
from hgloc.data.novel_views import NovelViews, check_depth, check_view_motion, smallest_fraction
from hgloc.data.prepare.stats import default_beta_from_poses
from hgloc.data.readers.formats import DEFAULT_FORMAT, find_format
from hgloc.data.shards import ShardDataset
from hgloc.data.splits import Holdout, holdout
from hgloc.losses import build_loss
from hgloc.models import build_model
from hgloc.paper import ADAM_BETAS, PAPER_BETA_NOTE, PAPER_BETA_SOURCE
from hgloc.training import signals
from hgloc.training.checkpoints import Checkpoints, Trained, read_position
from hgloc.training.config import TrainConfig
from hgloc.training.distributed import DistInfo, agreed, init_distributed, shutdown
from hgloc.training.loop import Preemption, Run, RunData, run_lock
from hgloc.training.precision import precision_context, resolve_precision
from hgloc.training.runfolder import check_out, read_metrics, remove_run, tensorboard
from hgloc.training.validation import Evaluator

__all__ = ["build_training", "train"]


def train(config: TrainConfig) -> Path:
    """Train one model on one scene; return the run folder.

    Args:
        config: every setting of the run (``hgloc train``'s options); under ``torchrun``
            every process gets the same.

    Raises:
        ValueError: a bad setting found before any data is read (an argument error: ``hgloc
            train`` exits 2): ``--beta``, ``--batch-size``, ``--resume`` with
            ``--overwrite``, ``--novel-views``/``--view-*`` out of range...
        HglocError: a configuration the data rejects, missing data, an existing run folder without
            ``resume``/``overwrite``, or a ``--resume`` without a usable ``last.pt``.
        DivergenceError: a non-finite loss or gradient; no checkpoint holds those weights.
        Preempted: SIGTERM or SIGINT stopped the run after the current step; ``last.pt``
            holds its exact position and the message the command that resumes it.
    """
    out = Path(config.out)
    # A second signal exits at once; files are renamed into place only when complete, so
    # removing this process's temporary files leaves the previous last.pt intact.
    with signals.StopSignals(on_second=lambda: signals.remove_own_temps(out)) as stop:
        d = init_distributed(resolve_device(config.device))
        try:
            return _train(config, d, stop)
        finally:
            shutdown(d)


def _check_config(config: TrainConfig, world: int) -> None:
    """Every check that needs no data, before the run folder is touched."""
    # Argument errors, found before any data is read: ValueError, exit code 2.
    config.check_options()
    if config.batch_size < 1 or config.batch_size % world:
        raise ValueError(
            f"--batch-size {config.batch_size} must be a positive multiple of the "
            f"number of processes ({world}): it is the global batch, split across ranks"
        )
    if config.batch_size // world < 2:
        raise ValueError(
            f"--batch-size {config.batch_size} gives {config.batch_size // world} frame(s) per "
            "process: BatchNorm needs at least 2"
        )
    if not config.resolved_beta() > 0:  # --beta paper: the scene's value, or an error now
        raise ValueError(f"--beta must be positive, got {config.beta}")


def _check_views(config: TrainConfig, world: int) -> None:
    """Reject ``--novel-views``/``--view-*`` values that the per-process batch or bounds rule out.

    Checked before any work; their ranges are the config's checks.
    """
    per_rank = config.batch_size // world  # each process replaces its share of its batch
    if 0 < config.novel_views < smallest_fraction(per_rank):
        raise ValueError(
            f"--novel-views {config.novel_views:g} replaces round({config.novel_views:g} x "
            f"{per_rank}) = 0 frames of each batch of {per_rank} per process: give at least "
            f"{smallest_fraction(per_rank):g} (one frame), or 0 for none"
        )
    check_view_motion(config.view_shift, config.view_rot)


def _novel_views(config: TrainConfig, full_train: ShardDataset) -> NovelViews | None:
    """The batch's novel views (``--novel-views``), or None when off."""
    if config.novel_views <= 0:
        return None
    where = f"{config.data}/{config.scene}"
    check_depth(full_train, config.view_min_valid, where)  # before any training step
    cam = full_train.camera
    return NovelViews(
        cam["K"],
        cam["label_from_color"],
        full_train.mean,
        fraction=config.novel_views,
        shift_m=config.view_shift,
        rot_deg=config.view_rot,
        min_valid=config.view_min_valid,
    )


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


def _resolve_beta(config: TrainConfig, full_train: ShardDataset) -> tuple[TrainConfig, str]:
    """Return the config with its beta fixed, and the rule that gave it (``beta_source``).

    Given: as given (``"given"``). ``--beta paper``: the per-scene value derived from the
    paper's test results (:data:`hgloc.paper.PAPER_TEST_BETA`, ``"paper test results"``).
    Default, on every data set: the training poses' spread (``"training poses"``), the
    manifest's ``default_beta`` written by ``hgloc prepare`` (docs/data-format.md), computed
    from the training split's poses for a manifest without one.

    Raises:
        HglocError: ``--beta paper`` on data that is not 7-Scenes.
    """
    rule, manifest = config.beta_rule(), full_train.manifest
    fmt = find_format(manifest.get("dataset", DEFAULT_FORMAT))
    if rule == PAPER_BETA_SOURCE and (fmt is None or not fmt.paper):
        raise HglocError(
            f"--beta paper: the paper's values are for 7-Scenes, not {manifest.get('dataset')} data"
        )
    if rule == "training poses" and "default_beta" not in manifest:
        q, t = full_train.poses()
        manifest = {"default_beta": default_beta_from_poses(q.numpy(), t.numpy())}
    return dataclasses.replace(config, beta=config.resolved_beta(manifest)), rule


def _full_config(
    config, model, d: DistInfo, device, precision: str, split: Holdout, *, beta_source: str
) -> dict:
    return {
        **dataclasses.asdict(config),
        # Absolute: the run and its checkpoints are read from any working directory.
        "data": str(Path(config.data).resolve()),
        "out": str(Path(config.out).resolve()),
        "beta": config.resolved_beta(),
        "beta_source": beta_source,
        **({"beta_note": PAPER_BETA_NOTE} if beta_source == PAPER_BETA_SOURCE else {}),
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


def build_training(config: TrainConfig, device: torch.device):
    """Return the run's ``(model, loss_fn, optimizer, scheduler)`` on ``device``.

    What :func:`train` trains, built the same way for anyone who times or inspects it
    (``benchmarks/table1_budget.py``): seeded initialisation, channels_last on CUDA, fused
    Adam (0.9, 0.99) over the model's and the loss's parameters, the multi-step schedule.

    Args:
        config: the run's configuration (model, loss and its resolved beta, lr, schedule,
            seed).
        device: where the model and the loss are built.

    Raises:
        HglocError: an unknown preset or option, or sizes the model cannot take.
    """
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
        lr=config.lr,
        betas=ADAM_BETAS,
        weight_decay=config.weight_decay,
        fused=True,
    )
    sched = torch.optim.lr_scheduler.MultiStepLR(
        opt, list(config.resolved_milestones()), config.lr_gamma
    )
    return model, loss_fn, opt, sched


def _device(config: TrainConfig, d: DistInfo) -> torch.device:
    if resolve_device(config.device) == "cuda":
        torch.cuda.set_device(d.local_rank)
        return torch.device("cuda", d.local_rank)
    return torch.device("cpu")


def _datasets(config: TrainConfig, d: DistInfo):
    """Return ``(full_train, test_ds, split, train_ds)``, checked for what training needs."""
    source = config.pose_source
    full_train = ShardDataset(
        config.data,
        config.scene,
        "train",
        in_memory=config.in_memory,
        pose_source=source,
        depth=config.novel_views > 0,
    )
    test_ds = ShardDataset(config.data, config.scene, "test", pose_source=source)
    split = holdout(*full_train.frame_ids(), config.val, where=f"{config.data}/{config.scene}")
    train_ds = Subset(full_train, split.train.tolist()) if split.enabled else full_train
    sizes = {"train": len(train_ds), "test": len(test_ds)}
    _check_data(config, sizes, full_train.image_size, d.world)
    return full_train, test_ds, split, train_ds


def _network(model: torch.nn.Module, config: TrainConfig, d: DistInfo, device) -> torch.nn.Module:
    """What the steps call: the model, wrapped in DDP under torchrun, compiled with --compile."""
    net = (
        torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
        if d.world > 1
        else model
    )
    return torch.compile(net) if config.compile else net


def _start_folder(out: Path, config: TrainConfig, full: dict, start: int) -> None:
    """Rank 0, holding the lock: clear the folder as asked, write config.json, metrics.jsonl."""
    if config.overwrite:
        remove_run(out)
    remove_stale_temps(out)  # what a killed run of this folder left
    config_text = json.dumps(full, indent=2, default=str) + "\n"
    atomic_write(out / "config.json", lambda p: p.write_text(config_text))
    kept = read_metrics(out / "metrics.jsonl", start - 1) if config.resume else []
    kept_text = "".join(line + "\n" for line in kept)
    atomic_write(out / "metrics.jsonl", lambda p: p.write_text(kept_text))


def _train(config: TrainConfig, d: DistInfo, stop: signals.StopSignals) -> Path:
    _check_config(config, d.world)
    _check_views(config, d.world)
    out = Path(config.out)
    check_out(out, config)
    device = _device(config, d)
    full_train, test_ds, split, train_ds = _datasets(config, d)
    views = _novel_views(config, full_train)
    precision = resolve_precision(device, config.precision)
    config, beta_source = _resolve_beta(config, full_train)
    model, loss_fn, opt, sched = build_training(config, device)
    mean, std, side = list(full_train.mean), list(full_train.std), min(full_train.image_size)
    stats = {"mean": mean, "std": std, "image_size": side}
    # What every checkpoint records of the data, with the pose set trained on.
    described = data_description(full_train.manifest, full_train.pose_source)
    augment = TrainAugment(
        tuple(config.crop_size), full_train.mean, full_train.std, jitter=config.jitter
    ).to(device)
    evaluator = Evaluator(config, full_train, test_ds, split)

    start, best, position = 1, math.inf, None
    if config.resume:
        start, best = restore_training_state(out / "last.pt", model, loss_fn, opt, sched, config)
        position = read_position(out / "last.pt", config, d, described)
    # Round-trip through JSON so checkpoints hold plain types only (weights_only loading).
    full = json.loads(
        json.dumps(
            _full_config(config, model, d, device, precision, split, beta_source=beta_source),
            default=str,
        )
    )
    full["pose_source"] = full_train.pose_source  # the set trained on, resolved
    net = _network(model, config, d, device)
    run = Run(
        config=config,
        d=d,
        device=device,
        precision=precision,
        trained=Trained(net=net, model=model, loss_fn=loss_fn, opt=opt, sched=sched),
        data=RunData(train_ds, augment, evaluator, views),
        files=Checkpoints(
            out=out,
            full_config=full,
            stats=stats,
            validation=split.description,
            best=best,
            saved=(start - 1, position["step"] if position else 0) if config.resume else None,
            data=described,
        ),
        preemption=Preemption(stop, position),
    )
    with contextlib.ExitStack() as stack:
        if d.main:
            stack.enter_context(run_lock(out))
            _start_folder(out, config, full, start)
            run.writer = tensorboard(out)
            stack.callback(run.close)
        with precision_context(device, precision):
            run.files.saved_at = time.monotonic()
            if agreed(stop, d, device):  # a signal while the run was being set up
                run.preempt(start - 1)
            for epoch in range(start, config.epochs + 1):
                run.epoch(epoch)
    return out
