"""Per-scene training on prepared shards, with the paper's schedule, checkpoints, resume and DDP.

``train(TrainConfig(...)) -> Path`` is the library entry point; ``hgloc train`` parses
arguments into a :class:`TrainConfig` and calls it. Under ``torchrun`` (``WORLD_SIZE > 1``)
the same function runs DistributedDataParallel: gloo on CPU, NCCL on CUDA.

Outputs in the run folder: ``config.json`` (everything needed to rerun), ``metrics.jsonl``
(one record per epoch), ``last.pt`` (weights + optimiser/scheduler/RNG state, every epoch)
and ``best.pt`` (weights with the lowest validation median translation error).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections import Counter
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.distributed as dist
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler
from tqdm.auto import tqdm

from hgloc import __version__
from hgloc.checkpoint import atomic_save, load_checkpoint, make_checkpoint
from hgloc.data.augment import TrainAugment
from hgloc.data.shards import ShardDataset
from hgloc.errors import CheckpointError, HglocError
from hgloc.evaluate import predict
from hgloc.losses import build_loss
from hgloc.metrics import format_result, pose_errors, summarize
from hgloc.models import build_model
from hgloc.utils import atomic_write, device_type

__all__ = ["DEFAULT_BETA", "TrainConfig", "default_beta", "train"]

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


def default_beta(scene: str) -> float:
    """Return the default beta for ``scene`` (see :data:`DEFAULT_BETA`)."""
    return DEFAULT_BETA.get(scene, 3.0)


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run needs; saved as ``RUN/config.json``.

    Defaults are the paper's: Adam (0.9, 0.99), weight decay 1e-5, batch 40, lr 1e-3 for
    50 epochs, 1e-4 for 40 and 1e-5 for 30 (milestones at 50/120 and 90/120 of ``epochs``
    unless given), dropout 0.5, random 224x224 crops.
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
    eval_every: int = 10
    resume: bool = False
    progress: bool = True

    def resolved_milestones(self) -> tuple[int, ...]:
        """Return the lr milestones: given ones, or the paper's 50/90 of 120 scaled to ``epochs``."""
        if self.milestones is not None:
            return tuple(int(m) for m in self.milestones)
        # At least 1: MultiStepLR applies a milestone of 0 before the first epoch.
        return (max(1, round(self.epochs * 50 / 120)), max(1, round(self.epochs * 90 / 120)))

    def resolved_beta(self) -> float:
        return float(self.beta) if self.beta is not None else default_beta(self.scene)


@dataclass
class _Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def _init_distributed(device_kind: str) -> _Dist:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return _Dist()
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device_kind == "cuda" else "gloo")
    return _Dist(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def _resolve_precision(device: torch.device, precision: str) -> str:
    """Return ``"bf16"`` or ``"fp32"`` for a ``--precision`` value on ``device``."""
    if precision == "auto":
        # bf16 autocast pays off on tensor cores with native bf16 (Ampere, compute 8.x, and
        # newer); older GPUs emulate it, so "auto" keeps fp32 there.
        native = device.type == "cuda" and torch.cuda.get_device_capability(device)[0] >= 8
        return "bf16" if native else "fp32"
    if precision not in ("fp32", "bf16"):
        raise HglocError(f"unknown precision {precision!r}: expected auto, fp32 or bf16")
    return precision


def _autocast(device: torch.device, precision: str):
    if _resolve_precision(device, precision) == "fp32":
        return nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)


def _validate(config: TrainConfig, world: int) -> None:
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


def _check_crop(config: TrainConfig, ds) -> None:
    h, w = ds.image_size
    ch, cw = config.crop_size
    if ch > h or cw > w:
        raise HglocError(
            f"--crop-size {ch}x{cw} is larger than the prepared images of {config.data}/"
            f"{config.scene} ({h}x{w}): prepare with a larger --image-size or crop smaller"
        )


def _epoch_seed(config: TrainConfig, epoch: int, rank: int) -> int:
    # Every source of randomness in an epoch (shuffling, crops, dropout) derives from
    # (seed, epoch, rank), so resuming at an epoch boundary reproduces a straight run.
    return (config.seed * 1_000_003 + epoch * 7919 + rank * 104_729) % (2**63)


def _loader(ds, config: TrainConfig, d: _Dist, epoch: int, device: torch.device) -> DataLoader:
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


def _full_config(config: TrainConfig, model, d: _Dist, device: torch.device) -> dict:
    return {
        **dataclasses.asdict(config),
        "beta": config.resolved_beta(),
        "milestones": list(config.resolved_milestones()),
        "model_config": model.config,
        "world_size": d.world,
        "batch_per_rank": config.batch_size // d.world,
        "device_resolved": str(device),
        "precision_resolved": _resolve_precision(device, config.precision),
        "hgloc_version": __version__,
        "torch_version": str(torch.__version__),
    }


def train(config: TrainConfig) -> Path:
    """Train one model on one scene; return the run folder.

    Raises:
        HglocError: bad configuration, missing data, or a ``--resume`` without a usable
            ``last.pt``.
    """
    d = _init_distributed(device_type(config.device))
    try:
        return _train(config, d)
    finally:
        if d.world > 1 and dist.is_initialized():
            dist.destroy_process_group()


def _train(config: TrainConfig, d: _Dist) -> Path:
    _validate(config, d.world)
    if device_type(config.device) == "cuda":
        torch.cuda.set_device(d.local_rank)
        device = torch.device("cuda", d.local_rank)
    else:
        device = torch.device("cpu")
    out = Path(config.out)
    train_ds = ShardDataset(config.data, config.scene, "train", in_memory=config.in_memory)
    test_ds = ShardDataset(config.data, config.scene, "test", in_memory=config.in_memory)
    _check_crop(config, train_ds)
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
    params = list(model.parameters()) + list(loss_fn.parameters())
    # The fused kernel is ~5x faster than the default on CPU (measured: 19 vs 94 ms per step
    # for 26M parameters) and is the fast path on CUDA too.
    opt = torch.optim.Adam(
        params, lr=config.lr, betas=(0.9, 0.99), weight_decay=config.weight_decay, fused=True
    )
    sched = torch.optim.lr_scheduler.MultiStepLR(
        opt, list(config.resolved_milestones()), config.lr_gamma
    )
    stats = {
        "mean": list(train_ds.mean),
        "std": list(train_ds.std),
        "image_size": min(train_ds.image_size),
    }
    augment = TrainAugment(
        tuple(config.crop_size), train_ds.mean, train_ds.std, jitter=config.jitter
    ).to(device)

    start, best = 1, math.inf
    if config.resume:
        start, best = _restore(out / "last.pt", model, loss_fn, opt, sched, config)
    # Round-trip through JSON so checkpoints hold plain types only (weights_only loading).
    full = json.loads(json.dumps(_full_config(config, model, d, device), default=str))
    net = (
        torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
        if d.world > 1
        else model
    )
    writer = None
    if d.main:
        out.mkdir(parents=True, exist_ok=True)
        config_text = json.dumps(full, indent=2, default=str) + "\n"
        atomic_write(out / "config.json", lambda p: p.write_text(config_text))
        kept = _read_metrics(out / "metrics.jsonl", start - 1) if config.resume else []
        kept_text = "".join(line + "\n" for line in kept)
        atomic_write(out / "metrics.jsonl", lambda p: p.write_text(kept_text))
        writer = _tensorboard(out)

    def save(name: str, epoch: int, resumable: bool) -> None:
        extra = {"optimizer": opt, "sched": sched, "loss_fn": loss_fn} if resumable else {}
        _save(out / name, model, full, stats, config, epoch, best, **extra)

    for epoch in range(start, config.epochs + 1):
        torch.manual_seed(_epoch_seed(config, epoch, d.rank))
        loader = _loader(train_ds, config, d, epoch, device)
        record = _train_epoch(net, loss_fn, opt, augment, loader, device, config, d, epoch)
        sched.step()
        if epoch == config.epochs or (config.eval_every and epoch % config.eval_every == 0):
            if d.main:
                record["val"] = _validation(model, test_ds, config, device)
                median = record["val"]["median_translation_m"]
                # A non-finite median never counts as better, but the last epoch writes a
                # best.pt if no validation produced one, so every finished run has one.
                better = math.isfinite(median) and median < best
                if better or (epoch == config.epochs and not (out / "best.pt").exists()):
                    best = median if better else best
                    save("best.pt", epoch, resumable=False)
            if d.world > 1:
                dist.barrier()  # the other ranks wait while rank 0 validates
        if d.main:
            tqdm.write(_epoch_line(record, config.epochs))
            with open(out / "metrics.jsonl", "a") as f:
                f.write(json.dumps(record) + "\n")
            save("last.pt", epoch, resumable=True)
            if writer is not None:
                scalars = {**record, **{f"val/{k}": v for k, v in record.get("val", {}).items()}}
                for k, v in scalars.items():
                    if isinstance(v, (int, float)):
                        writer.add_scalar(k, v, epoch)
    if writer is not None:
        writer.close()
    return out


def _train_epoch(net, loss_fn, opt, augment, loader, device, config, d: _Dist, epoch: int) -> dict:
    net.train()
    total = {"loss": 0.0, "loss_t": 0.0, "loss_q": 0.0}
    seen, t0 = 0, time.perf_counter()
    bar = tqdm(
        loader,
        desc=f"epoch {epoch}/{config.epochs}",
        disable=not (config.progress and d.main),
        leave=False,
        unit="batch",
    )
    for batch in bar:
        image = batch["image"].to(device, non_blocking=True)
        q_true = batch["q"].to(device, non_blocking=True)
        t_true = batch["t"].to(device, non_blocking=True)
        x = augment(image)
        if device.type == "cuda":
            x = x.contiguous(memory_format=torch.channels_last)
        with _autocast(device, config.precision):
            q_pred, t_pred = net(x)
        loss, parts = loss_fn(q_pred.float(), t_pred.float(), q_true, t_true)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if d.world > 1:
            _average_gradients(loss_fn)
        opt.step()
        n = image.shape[0]
        seen += n
        total["loss"] += loss.item() * n
        total["loss_t"] += parts["loss_t"].item() * n
        total["loss_q"] += parts["loss_q"].item() * n
        bar.set_postfix(
            loss=f"{loss.item():.4f}", img_s=f"{seen * d.world / (time.perf_counter() - t0):.1f}"
        )
    elapsed = time.perf_counter() - t0
    if d.world > 1:  # epoch means over all ranks' frames, not rank 0's alone
        sums = torch.tensor(
            [total["loss"], total["loss_t"], total["loss_q"], seen],
            dtype=torch.float64,
            device=device,
        )
        dist.all_reduce(sums)
        total = dict(zip(("loss", "loss_t", "loss_q"), sums[:3].tolist()))
        seen = int(sums[3].item()) // d.world
    record = {"epoch": epoch, "lr": opt.param_groups[0]["lr"], "time_s": elapsed}
    record.update({k: v / max(seen * d.world, 1) for k, v in total.items()})
    record["images_per_s"] = seen * d.world / elapsed if elapsed > 0 else 0.0
    if hasattr(loss_fn, "s_t"):
        record["s_t"], record["s_q"] = float(loss_fn.s_t), float(loss_fn.s_q)
    return record


def _epoch_line(record: dict, epochs: int) -> str:
    line = (
        f"epoch {record['epoch']}/{epochs}  loss {record['loss']:.4f} "
        f"(t {record['loss_t']:.4f}, q {record['loss_q']:.4f})  lr {record['lr']:.0e}  "
        f"{record['images_per_s']:.0f} img/s"
    )
    if "val" in record:
        v = record["val"]
        line += f"  val {format_result(v['median_translation_m'], v['median_rotation_deg'])}"
    return line


def _average_gradients(module: torch.nn.Module) -> None:
    # DDP averages the model's gradients; the learned loss weights live outside the DDP
    # module, so average theirs here or the ranks' s_t, s_q would drift apart.
    for p in module.parameters():
        if p.grad is not None:
            dist.all_reduce(p.grad)
            p.grad /= dist.get_world_size()


def _validation(model, test_ds, config: TrainConfig, device: torch.device) -> dict:
    pred = predict(
        model, test_ds, tuple(config.crop_size), test_ds.mean, test_ds.std, device, workers=0
    )
    t_err, r_err = pose_errors(pred["q_pred"], pred["t_pred"], pred["q_true"], pred["t_true"])
    s = summarize(t_err, r_err)
    return {
        k: s[k]
        for k in (
            "median_translation_m",
            "median_rotation_deg",
            "mean_translation_m",
            "mean_rotation_deg",
        )
    }


def _save(
    path, model, full, stats, config, epoch, best, optimizer=None, sched=None, loss_fn=None
) -> None:
    """Write a checkpoint; with ``optimizer`` it is resumable (a ``last.pt``), else lean."""
    ckpt = make_checkpoint(
        model,
        stats=stats,
        crop_size=list(config.crop_size),
        image_size=stats["image_size"],
        scene=config.scene,
        epoch=epoch,
        train_config=full,
    )
    ckpt["best_median_translation_m"] = best if math.isfinite(best) else None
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
    saved_loss = ckpt.get("train_config", {}).get("loss")
    if saved_loss is not None and saved_loss != config.loss:
        raise CheckpointError(
            f"--resume: {path} was trained with --loss {saved_loss}, not {config.loss}"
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
    best = ckpt.get("best_median_translation_m")
    return done + 1, math.inf if best is None else float(best)
