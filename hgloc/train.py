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
(one record per epoch), ``last.pt`` (weights + optimiser/scheduler/RNG state, every epoch),
``final.pt`` (weights at the end of the schedule) and, with validation, ``best.pt``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler, Subset
from tqdm.auto import tqdm

from hgloc import __version__
from hgloc.checkpoint import atomic_save, load_checkpoint, make_checkpoint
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
from hgloc.errors import CheckpointError, DivergenceError, HglocError
from hgloc.evaluate import mean_pose, predict
from hgloc.losses import build_loss
from hgloc.metrics import format_result, pose_errors, summarize
from hgloc.models import build_model
from hgloc.precision import autocast, precision_context, resolve_precision
from hgloc.utils import atomic_write, device_type

__all__ = [
    "DEFAULT_BETA",
    "RUN_FILES",
    "TrainConfig",
    "default_beta",
    "train",
    "validation_score",
]

#: Default beta per 7-Scenes scene. The paper only says beta lies in 1..10; these values
#: balance the two loss terms at the paper's own HourglassSum-Pose errors (beta ~ t_med /
#: ||q - q'|| with ||q - q'|| ~ rot_med / 2 in radians), rounded. Other scenes get 3.
DEFAULT_BETA = {
    "chess": 3.0,
    "fire": 3.0,
    "heads": 2.0,
    "office": 3.0,
    "pumpkin": 4.0,
    "redkitchen": 3.0,
    "stairs": 3.0,
}

#: What a run writes into its folder; a folder holding any of them is a run that only
#: ``--resume`` continues and only ``--overwrite`` replaces.
RUN_FILES = ("config.json", "metrics.jsonl", "last.pt", "final.pt", "best.pt", "tb")

END_OF_SCHEDULE = "end of schedule"


def default_beta(scene: str) -> float:
    """Return the default beta for ``scene`` (see :data:`DEFAULT_BETA`)."""
    return DEFAULT_BETA.get(scene, 3.0)


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs; saved as ``RUN/config.json``.

    Defaults are the paper's: Adam (0.9, 0.99), weight decay 1e-5, batch 40, lr 1e-3 for
    50 epochs, 1e-4 for 40 and 1e-5 for 30 (milestones at 50/120 and 90/120 of ``epochs``
    unless given), dropout 0.5, random 224x224 crops. ``val`` holds frames out of the
    training split (``none``, ``auto``, ``seq-N[,seq-M]``, see :mod:`hgloc.data.splits`);
    ``monitor_test`` records test-split errors every ``eval_every`` epochs, for curves only.
    """

    data: str
    scene: str
    out: str
    model: str = "hourglasssum-pose"
    model_options: dict = field(default_factory=dict)
    epochs: int = 120
    milestones: tuple[int, ...] | None = None
    lr: float = 1e-3
    lr_gamma: float = 0.1
    weight_decay: float = 1e-5
    batch_size: int = 40
    beta: float | None = None
    loss: str = "beta"
    encoder_weights: str | None = "imagenet"
    crop_size: tuple[int, int] = (224, 224)
    jitter: float | None = None
    device: str = "auto"
    precision: str = "auto"
    workers: int = 4
    in_memory: bool = False
    seed: int = 0
    val: str = "none"
    monitor_test: bool = False
    eval_every: int = 10
    resume: bool = False
    overwrite: bool = False
    progress: bool = True

    def resolved_milestones(self) -> tuple[int, ...]:
        """Return the lr milestones: given ones, or the paper's 50/90 of 120 scaled to ``epochs``."""
        if self.milestones is not None:
            return tuple(int(m) for m in self.milestones)
        # At least 1: MultiStepLR applies a milestone of 0 before the first epoch.
        return (max(1, round(self.epochs * 50 / 120)), max(1, round(self.epochs * 90 / 120)))

    def resolved_beta(self) -> float:
        return float(self.beta) if self.beta is not None else default_beta(self.scene)


def validation_score(errors: dict, baseline: dict) -> float:
    """Return the score that picks ``best.pt``: lower is better.

    ``median_t / baseline_median_t + median_r / baseline_median_r``, where the baseline is
    the mean-pose predictor (the training frames' mean pose) on the same validation frames:
    each error is measured against what knowing nothing about the image achieves, so
    neither metres nor degrees dominate. A perfect model scores 0, the mean pose 2.
    """
    eps = 1e-9
    return errors["median_translation_m"] / max(baseline["median_translation_m"], eps) + errors[
        "median_rotation_deg"
    ] / max(baseline["median_rotation_deg"], eps)


def train(config: TrainConfig) -> Path:
    """Train one model on one scene; return the run folder.

    Raises:
        HglocError: bad configuration, missing data, an existing run folder without
            ``resume``/``overwrite``, or a ``--resume`` without a usable ``last.pt``.
        DivergenceError: a non-finite loss or gradient; no checkpoint holds those weights.
    """
    d = init_distributed(device_type(config.device))
    try:
        return _train(config, d)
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
    if config.loss not in ("beta", "learned"):
        raise HglocError(f"unknown loss {config.loss!r}: expected beta or learned")
    if not config.resolved_beta() > 0:
        raise HglocError(f"--beta must be positive, got {config.beta}")
    if config.eval_every < 0:
        raise HglocError(
            f"--eval-every must be 0 (only at the end) or more, got {config.eval_every}"
        )
    if config.resume and config.overwrite:
        raise HglocError(
            "--resume and --overwrite exclude each other: continue a run, or replace it"
        )
    parse_val(config.val)


def _check_out(out: Path, config: TrainConfig) -> None:
    """Refuse an output folder that cannot be one, or that holds a run we were not told to touch."""
    if out.exists() and not out.is_dir():
        raise HglocError(f"--out {out}: exists and is not a folder")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise HglocError(f"--out {out}: {parent} is a file, not a folder")
    if out.is_dir() and config.resume:
        return
    existing = [n for n in RUN_FILES if (out / n).exists()]
    if existing and not config.overwrite:
        raise HglocError(
            f"--out {out} already holds a run ({', '.join(existing)}): pass --resume to "
            "continue it or --overwrite to replace it"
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


def _epoch_seed(config: TrainConfig, epoch: int, rank: int) -> int:
    # Every source of randomness in an epoch (shuffling, crops, dropout) derives from
    # (seed, epoch, rank), so resuming at an epoch boundary reproduces a straight run.
    return (config.seed * 1_000_003 + epoch * 7919 + rank * 104_729) % (2**63)


def _loader(ds, config: TrainConfig, d: DistInfo, epoch: int, device: torch.device) -> DataLoader:
    per_rank = config.batch_size // d.world
    if d.world > 1:
        sampler = DistributedSampler(
            ds, num_replicas=d.world, rank=d.rank, shuffle=True, seed=config.seed
        )
        sampler.set_epoch(epoch)
    else:
        g = torch.Generator().manual_seed(_epoch_seed(config, epoch, 0))
        sampler = RandomSampler(ds, generator=g)
    return DataLoader(
        ds,
        batch_size=per_rank,
        sampler=sampler,
        num_workers=config.workers,
        # A last batch of one frame would break BatchNorm's training statistics.
        drop_last=len(ds) // d.world > per_rank,
        pin_memory=device.type == "cuda",
        persistent_workers=False,
    )


def _tensorboard(out: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:  # tensorboard is optional
        return None
    return SummaryWriter(str(out / "tb"))


def _read_metrics(path: Path, upto_epoch: int) -> list[str]:
    if not path.exists():
        return []
    kept = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["epoch"] <= upto_epoch:
                kept.append(line)
        except (ValueError, KeyError, TypeError):
            continue  # a line half-written when the run was killed
    return kept


def _full_config(config, model, d: DistInfo, device, precision: str, split: Holdout) -> dict:
    return {
        **dataclasses.asdict(config),
        "beta": config.resolved_beta(),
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


class _Evaluator:
    """Errors on the held-out validation frames (with their score) and the monitored test split."""

    def __init__(self, config: TrainConfig, full_train: ShardDataset, test_ds, split: Holdout):
        self.config, self.split, self.test_ds = config, split, test_ds
        self.val_ds = Subset(full_train, split.val.tolist()) if split.enabled else None
        self.baseline = None
        if split.enabled:
            q, t = full_train.poses()
            q_mean, t_mean = mean_pose(q[split.train], t[split.train])
            qv, tv = q[split.val], t[split.val]
            self.baseline = _errors(q_mean.expand_as(qv), t_mean.expand_as(tv), qv, tv)
        self.mean, self.std = full_train.mean, full_train.std

    def due(self, epoch: int) -> bool:
        every = self.config.eval_every
        active = self.val_ds is not None or self.config.monitor_test
        return active and (epoch == self.config.epochs or bool(every and epoch % every == 0))

    def __call__(self, model, device) -> dict:
        record = {}
        if self.val_ds is not None:
            val = self._run(model, self.val_ds, device)
            val["score"] = validation_score(val, self.baseline)
            record["val"] = val
        if self.config.monitor_test:
            record["test"] = self._run(model, self.test_ds, device)
        return record

    def _run(self, model, ds, device) -> dict:
        pred = predict(model, ds, tuple(self.config.crop_size), self.mean, self.std, device)
        return _errors(pred["q_pred"], pred["t_pred"], pred["q_true"], pred["t_true"])


def _errors(q_pred, t_pred, q_true, t_true) -> dict:
    s = summarize(*pose_errors(q_pred, t_pred, q_true, t_true))
    keys = (
        "median_translation_m",
        "median_rotation_deg",
        "mean_translation_m",
        "mean_rotation_deg",
    )
    return {k: s[k] for k in keys}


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


def _train(config: TrainConfig, d: DistInfo) -> Path:
    _check_config(config, d.world)
    out = Path(config.out)
    _check_out(out, config)
    if device_type(config.device) == "cuda":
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
    model, loss_fn, opt, sched = _build(config, device)
    stats = {
        "mean": list(full_train.mean),
        "std": list(full_train.std),
        "image_size": min(full_train.image_size),
    }
    augment = TrainAugment(
        tuple(config.crop_size), full_train.mean, full_train.std, jitter=config.jitter
    ).to(device)
    evaluator = _Evaluator(config, full_train, test_ds, split)

    start, best = 1, math.inf
    if config.resume:
        start, best = _restore(out / "last.pt", model, loss_fn, opt, sched, config)
    # Round-trip through JSON so checkpoints hold plain types only (weights_only loading).
    full = json.loads(
        json.dumps(_full_config(config, model, d, device, precision, split), default=str)
    )
    net = (
        torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
        if d.world > 1
        else model
    )
    writer = None
    if d.main:
        if config.overwrite:
            _remove_run(out)
        out.mkdir(parents=True, exist_ok=True)
        config_text = json.dumps(full, indent=2, default=str) + "\n"
        atomic_write(out / "config.json", lambda p: p.write_text(config_text))
        kept = _read_metrics(out / "metrics.jsonl", start - 1) if config.resume else []
        kept_text = "".join(line + "\n" for line in kept)
        atomic_write(out / "metrics.jsonl", lambda p: p.write_text(kept_text))
        writer = _tensorboard(out)

    def save(name: str, epoch: int, selected_on: str, resumable: bool) -> None:
        extra = {"optimizer": opt, "sched": sched, "loss_fn": loss_fn} if resumable else {}
        _save(out / name, model, full, stats, config, epoch, best, selected_on, **extra)

    validation = f"validation: {split.description}"
    with precision_context(device, precision):
        for epoch in range(start, config.epochs + 1):
            torch.manual_seed(_epoch_seed(config, epoch, d.rank))
            loader = _loader(train_ds, config, d, epoch, device)
            record = _train_epoch(
                net, loss_fn, opt, augment, loader, device, config, d, epoch, precision
            )
            _check_weights(model, out, epoch)
            sched.step()
            if evaluator.due(epoch):
                if d.main:
                    record.update(evaluator(model, device))
                    score = record.get("val", {}).get("score", math.nan)
                    # A non-finite score never counts as better, but the last epoch writes a
                    # best.pt if no validation produced one, so every validated run has one.
                    better = math.isfinite(score) and score < best
                    if "val" in record and (
                        better or (epoch == config.epochs and not (out / "best.pt").exists())
                    ):
                        best = score if better else best
                        save("best.pt", epoch, validation, resumable=False)
                if d.world > 1:
                    torch.distributed.barrier()  # the other ranks wait while rank 0 evaluates
            if d.main:
                tqdm.write(_epoch_line(record, config.epochs))
                with open(out / "metrics.jsonl", "a") as f:
                    f.write(json.dumps(record) + "\n")
                save("last.pt", epoch, END_OF_SCHEDULE, resumable=True)
                if epoch == config.epochs:
                    save("final.pt", epoch, END_OF_SCHEDULE, resumable=False)
                if writer is not None:
                    _log_scalars(writer, record, epoch)
    if writer is not None:
        writer.close()
    return out


def _remove_run(out: Path) -> None:
    for name in RUN_FILES:
        p = out / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()


def _log_scalars(writer, record: dict, epoch: int) -> None:
    scalars = {k: v for k, v in record.items() if isinstance(v, (int, float))}
    for split in ("val", "test"):
        scalars.update({f"{split}/{k}": v for k, v in record.get(split, {}).items()})
    for k, v in scalars.items():
        writer.add_scalar(k, v, epoch)


def _grad_norm(params) -> torch.Tensor:
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(())
    if hasattr(torch.nn.utils, "get_total_norm"):
        return torch.nn.utils.get_total_norm(grads)
    return torch.stack(torch._foreach_norm(grads)).norm()


#: Steps between the checks for a non-finite loss or gradient (each check syncs the device).
_CHECK_EVERY = 10


def _train_epoch(
    net, loss_fn, opt, augment, loader, device, config, d: DistInfo, epoch: int, precision: str
) -> dict:
    net.train()
    params = [p for g in opt.param_groups for p in g["params"]]
    sums = torch.zeros(3, dtype=torch.float64, device=device)  # loss, loss_t, loss_q (x frames)
    first_bad = torch.full((5,), math.nan, dtype=torch.float64, device=device)  # step, parts, norm
    seen, t0 = 0, time.perf_counter()
    bar = tqdm(
        loader,
        desc=f"epoch {epoch}/{config.epochs}",
        disable=not (config.progress and d.main),
        leave=False,
        unit="batch",
    )
    for step, batch in enumerate(bar, 1):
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
        # Tracked on the device (no sync per step); checked every _CHECK_EVERY steps, and
        # always before anything is saved. Weights updated from a bad step are never saved.
        values = torch.stack([loss.detach(), parts["loss_t"].detach(), parts["loss_q"].detach()])
        norm = _grad_norm(params).to(device)
        bad = ~(torch.isfinite(values).all() & torch.isfinite(norm))
        now = torch.cat([torch.tensor([step], dtype=torch.float64, device=device),
                         values.double(), norm.double().reshape(1)])  # fmt: skip
        first_bad = torch.where(bad & first_bad[0].isnan(), now, first_bad)
        opt.step()
        n = image.shape[0]
        seen += n
        sums += values.double() * n
        if step % _CHECK_EVERY == 0:
            _raise_if_diverged(first_bad, config, epoch, len(loader))
            bar.set_postfix(
                loss=f"{sums[0].item() / seen:.4f}",
                img_s=f"{seen * d.world / (time.perf_counter() - t0):.1f}",
            )
    _raise_if_diverged(first_bad, config, epoch, len(loader))
    elapsed = time.perf_counter() - t0
    # Epoch means over all ranks' frames, not rank 0's alone.
    totals = all_reduce_sum(torch.cat([sums, sums.new_tensor([seen])]), d).tolist()
    frames = max(totals[3], 1)
    record = {"epoch": epoch, "lr": opt.param_groups[0]["lr"], "time_s": elapsed}
    record.update({k: v / frames for k, v in zip(("loss", "loss_t", "loss_q"), totals)})
    record["images_per_s"] = totals[3] / elapsed if elapsed > 0 else 0.0
    if hasattr(loss_fn, "s_t"):
        record["s_t"], record["s_q"] = float(loss_fn.s_t), float(loss_fn.s_q)
    return record


def _raise_if_diverged(first_bad: torch.Tensor, config: TrainConfig, epoch: int, steps: int):
    step, loss, loss_t, loss_q, norm = first_bad.tolist()
    if math.isnan(step):
        return
    raise DivergenceError(
        f"training diverged at epoch {epoch}, step {int(step)}/{steps}: loss {loss:.4g} "
        f"(t {loss_t:.4g}, q {loss_q:.4g}), gradient norm {norm:.4g}. "
        + _last_good(Path(config.out))
        + f" Try a lower --lr (this run: {config.lr:g}) or --precision fp32"
        f" (this run: {config.precision}), then continue with --resume and the new settings."
    )


def _last_good(out: Path) -> str:
    path = out / "last.pt"
    if path.is_file():
        try:
            epoch = load_checkpoint(path)["epoch"]
        except CheckpointError:
            epoch = "?"
        return f"No checkpoint holds the diverged weights; {path} (epoch {epoch}) is the last good state."
    return "No checkpoint holds the diverged weights; none was written before (restart with --overwrite)."


def _check_weights(model: torch.nn.Module, out: Path, epoch: int) -> None:
    bad = sum(int(not bool(torch.isfinite(p).all())) for p in model.parameters())
    if bad:
        raise DivergenceError(
            f"training diverged in epoch {epoch}: {bad} parameter tensor(s) became non-finite. "
            + _last_good(out)
            + " Try a lower --lr or --precision fp32, then continue with --resume."
        )


def _epoch_line(record: dict, epochs: int) -> str:
    line = (
        f"epoch {record['epoch']}/{epochs}  loss {record['loss']:.4f} "
        f"(t {record['loss_t']:.4f}, q {record['loss_q']:.4f})  lr {record['lr']:.0e}  "
        f"{record['images_per_s']:.0f} img/s"
    )
    if "val" in record:
        v = record["val"]
        line += f"  val {format_result(v['median_translation_m'], v['median_rotation_deg'])}"
        line += f" (score {v['score']:.3f})"
    if "test" in record:
        v = record["test"]
        line += f"  test {format_result(v['median_translation_m'], v['median_rotation_deg'])}"
    return line


def _save(
    path, model, full, stats, config, epoch, best, selected_on,
    optimizer=None, sched=None, loss_fn=None,
) -> None:  # fmt: skip
    """Write a checkpoint; with ``optimizer`` it is resumable (a ``last.pt``), else lean."""
    ckpt = make_checkpoint(
        model,
        stats=stats,
        crop_size=list(config.crop_size),
        image_size=stats["image_size"],
        scene=config.scene,
        epoch=epoch,
        train_config=full,
        selected_on=selected_on,
        epochs=config.epochs,
    )
    ckpt["best_val_score"] = best if math.isfinite(best) else None
    if optimizer is not None:
        ckpt["optimizer"] = optimizer.state_dict()
        ckpt["scheduler"] = sched.state_dict()
        ckpt["loss_state"] = loss_fn.state_dict()
        ckpt["rng"] = torch.get_rng_state()
    atomic_save(ckpt, path)


def _match_state_layout(opt: torch.optim.Optimizer) -> None:
    # load_state_dict keeps the saved tensors' strides, but the fused Adam kernel assumes
    # each moment buffer has its parameter's layout (channels_last on CUDA, contiguous on
    # CPU): a resume on the other kind of device would otherwise silently corrupt updates.
    for group in opt.param_groups:
        for p in group["params"]:
            state = opt.state.get(p, {})
            for k, v in state.items():
                if isinstance(v, torch.Tensor) and v.shape == p.shape:
                    state[k] = torch.empty_like(p).copy_(v)


def _restore(path: Path, model, loss_fn, opt, sched, config: TrainConfig) -> tuple[int, float]:
    if not path.exists():
        raise CheckpointError(f"--resume: {path} does not exist (nothing to resume)")
    ckpt = load_checkpoint(path)
    if "optimizer" not in ckpt:
        raise CheckpointError(f"--resume: {path} holds no optimiser state (not a last.pt)")
    if ckpt["model_config"] != model.config:
        raise CheckpointError(
            f"--resume: {path} was written for model {ckpt['model_config']}, "
            f"but this run builds {model.config}"
        )
    saved = ckpt.get("train_config", {})
    for key, flag in (("loss", "--loss"), ("val", "--val")):
        if key in saved and saved[key] != getattr(config, key):
            raise CheckpointError(
                f"--resume: {path} was trained with {flag} {saved[key]}, not {getattr(config, key)}"
            )
    try:
        model.load_state_dict(ckpt["model"])
        loss_fn.load_state_dict(ckpt["loss_state"])
        opt.load_state_dict(ckpt["optimizer"])
        sched.load_state_dict(ckpt["scheduler"])
        torch.set_rng_state(ckpt["rng"])
    except (RuntimeError, ValueError, KeyError, TypeError) as err:
        raise CheckpointError(f"--resume: {path} does not fit this run: {err}") from None
    _match_state_layout(opt)
    done = int(ckpt["epoch"])
    # The schedule follows this run's configuration (a resumed run may extend --epochs):
    # reapply its milestones, multiplying the way MultiStepLR does so the lr is bit-identical.
    milestones = config.resolved_milestones()
    sched.milestones = Counter(milestones)
    lr = config.lr
    for m in sorted(milestones):
        if m <= done:
            lr *= config.lr_gamma
    for group in opt.param_groups:
        group["lr"] = lr
        group["weight_decay"] = config.weight_decay
    best = ckpt.get("best_val_score")
    return done + 1, math.inf if best is None else float(best)
