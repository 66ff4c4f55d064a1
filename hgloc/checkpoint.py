"""Self-describing checkpoints: model config, weights, normalisation stats and crop size.

A checkpoint is a plain dict saved with :func:`torch.save` and always loaded with
``torch.load(..., weights_only=True)``, so opening one never runs pickled code. No
checkpoint with non-finite weights is ever written (:func:`make_checkpoint` and
:func:`atomic_save` refuse), and one that holds them (an old diverged run) is refused by
:func:`model_from_checkpoint`.

A run's checkpoints also carry what ``eval``, ``localize`` and ``export`` need of its data
(:func:`data_description`), so they work without it and from any working directory.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import zipfile
from collections import Counter
from collections.abc import Mapping
from pathlib import Path

import torch

from hgloc import __version__
from hgloc.core.atomic import atomic_write, remove_stale_temps
from hgloc.core.errors import CheckpointError
from hgloc.data.readers.formats import DEFAULT_FORMAT
from hgloc.models import model_from_config
from hgloc.paper import IMAGE_SIZE

__all__ = [
    "DATA_KEYS",
    "FORMAT",
    "VERSION",
    "assert_finite_state",
    "atomic_save",
    "check_finite_weights",
    "data_description",
    "data_fingerprint",
    "is_torch_checkpoint",
    "load_checkpoint",
    "make_checkpoint",
    "match_state_layout",
    "model_from_checkpoint",
    "nonfinite_parameters",
    "restore_training_state",
    "save_run_checkpoint",
    "trained_pose_source",
]

FORMAT = "hgloc-checkpoint"
VERSION = 1
_REQUIRED = ("model_config", "model", "stats", "crop_size", "image_size")
#: What a training run's checkpoints record of its data besides ``stats``, ``crop_size`` and
#: ``image_size`` (:func:`data_description`); older checkpoints lack them.
DATA_KEYS = (
    "source_image_size",
    "shard_image_size",
    "units",
    "pose_source",
    "intrinsics",
    "dataset",
    "data_fingerprint",
)


def data_fingerprint(manifest: Mapping) -> str:
    """Return a short hash of a prepared scene's content, as its manifest describes it.

    Over the scene name, the stored image size, the mean/std and, per split, the frame count
    and each shard's file name, frame count and fingerprint: a copy of the data in another
    folder has the same fingerprint, a re-prepared or changed scene another.

    Args:
        manifest: the prepared scene's parsed ``manifest.json``.

    Returns:
        The first 16 hex digits of the SHA-256 of those fields.
    """
    splits = {
        name: {
            "frames": int(split.get("frames", 0)),
            "shards": [
                [sh.get("file"), int(sh.get("frames", 0)), sh.get("fingerprint")]
                for sh in split.get("shards", [])
            ],
        }
        for name, split in manifest.get("splits", {}).items()
    }
    key = {
        "scene": manifest.get("scene"),
        "image_size": [int(v) for v in manifest.get("image_size", [])],
        "mean": [float(v) for v in manifest.get("mean", [])],
        "std": [float(v) for v in manifest.get("std", [])],
        "splits": splits,
    }
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def data_description(manifest: Mapping, pose_source: str | None = None) -> dict:
    """Return the :data:`DATA_KEYS` a run's checkpoints record, from its scene's manifest.

    ``source_image_size``: ``[H, W]`` of the camera images before ``prepare`` rescaled them
    (None when the manifest does not say); ``shard_image_size``: ``[h, w]`` as stored;
    ``units`` (``"m"`` unless the manifest says otherwise); ``pose_source`` (the pose set
    trained on, ``pose_source`` as :class:`~hgloc.data.shards.ShardDataset` resolved it, else
    ``"original"``); ``intrinsics`` (the manifest's, else None);
    ``dataset``; ``data_fingerprint`` (:func:`data_fingerprint`).

    Args:
        manifest: the prepared scene's parsed ``manifest.json``.
        pose_source: the pose set the run trains on, as the dataset resolved it; None
            records ``"original"``.
    """
    size = manifest.get("source_image_size")
    return {
        "source_image_size": [int(v) for v in size] if size else None,
        "shard_image_size": [int(v) for v in manifest.get("image_size", [])],
        "units": manifest.get("units", "m"),
        "pose_source": pose_source or "original",
        "intrinsics": manifest.get("intrinsics"),
        "dataset": manifest.get("dataset", DEFAULT_FORMAT),
        "data_fingerprint": data_fingerprint(manifest),
    }


def trained_pose_source(ckpt: Mapping) -> str:
    """Return the pose set (``prepare --pose-source``) the checkpoint ``ckpt`` was trained on.

    Its ``train_config["pose_source"]`` (or the :data:`DATA_KEYS` copy); a checkpoint written
    before checkpoints named their pose set was trained on ``"original"``, the dataset's own
    poses (the only set there was): never the manifest's first set, which may be another.

    Args:
        ckpt: a loaded checkpoint dict (:func:`load_checkpoint`).
    """
    named = (ckpt.get("train_config") or {}).get("pose_source") or ckpt.get("pose_source")
    return named if isinstance(named, str) and named else "original"


def _unwrap(model: torch.nn.Module) -> torch.nn.Module:
    return model.module if hasattr(model, "module") else model


def nonfinite_parameters(state: Mapping) -> tuple[list[str], int]:
    """Return ``(names, total)``: the non-finite tensors of ``state``, and the number of tensors.

    ``names`` are the floating-point (or complex) tensors holding a NaN or an infinity;
    ``total`` counts all floating-point tensors, parameters and buffers alike.

    Args:
        state: a state dict, name -> tensor; entries that are not floating-point tensors
            are ignored.
    """
    bad, total = [], 0
    for name, v in state.items():
        if isinstance(v, torch.Tensor) and (v.is_floating_point() or v.is_complex()):
            total += 1
            if not bool(torch.isfinite(v).all()):
                bad.append(name)
    return bad, total


def _nonfinite_text(bad: list[str], total: int) -> str:
    shown = ", ".join(bad[:3]) + (", ..." if len(bad) > 3 else "")
    return f"non-finite weights in {len(bad)} of {total} parameters [{shown}]"


def assert_finite_state(state: Mapping, what: str = "the model") -> bool:
    """Return True when every floating-point tensor of the state dict ``state`` is finite.

    For training loops: call it on ``model.state_dict()`` before writing a checkpoint (or
    after an optimiser step) to stop a diverged run before its weights reach a file.

    Args:
        state: a state dict (``model.state_dict()``).
        what: what the state is of, as the message begins (``"the model"``).

    Raises:
        CheckpointError: "<what> has non-finite weights in N of M parameters [names]
            (a diverged run?); refusing to write a checkpoint of it".
    """
    bad, total = nonfinite_parameters(state)
    if bad:
        raise CheckpointError(
            f"{what} has {_nonfinite_text(bad, total)} (a diverged run?); "
            "refusing to write a checkpoint of it"
        )
    return True


def check_finite_weights(ckpt: Mapping, path="checkpoint") -> None:
    """Check that a loaded checkpoint's model weights are all finite.

    Args:
        ckpt: a loaded checkpoint dict; its ``model`` state dict is checked.
        path: the checkpoint's file, as the message names it.

    Raises:
        CheckpointError: "<path>: holds non-finite weights in N of M parameters (a diverged
            run?); use an earlier checkpoint [names]".
    """
    bad, total = nonfinite_parameters(ckpt.get("model", {}))
    if bad:
        shown = ", ".join(bad[:3]) + (", ..." if len(bad) > 3 else "")
        raise CheckpointError(
            f"{path}: holds non-finite weights in {len(bad)} of {total} parameters "
            f"(a diverged run?); use an earlier checkpoint [non-finite: {shown}]"
        )


def make_checkpoint(
    model, *, stats: dict, crop_size, scene: str, epoch: int, image_size: int = IMAGE_SIZE, **extra
) -> dict:
    """Return the checkpoint dict of ``model`` (its ``config`` and weights) and its data settings.

    Args:
        model: an hgloc model with a ``config`` dict (or a DDP/DataParallel wrapper of one);
            its weights are copied to the CPU.
        stats: the training images' per-channel normalisation, ``{"mean": [3], "std": [3]}``
            on the 0..1 scale.
        crop_size: ``(H, W)`` of the network's input crops, pixels.
        scene: the scene trained on (``"chess"``).
        epoch: the number of epochs completed.
        image_size: the smaller image side, pixels, that images are resized to before cropping.
        **extra: further keys of plain types (``train_config``, the :data:`DATA_KEYS`, ...).

    Raises:
        CheckpointError: the model's weights are not all finite (see :func:`assert_finite_state`).
    """
    model = _unwrap(model)
    weights = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    assert_finite_state(weights, f"model {model.config.get('name', '')}".strip())
    return {
        "format": FORMAT,
        "version": VERSION,
        "hgloc_version": __version__,
        "model_config": dict(model.config),
        "model": weights,
        "stats": {
            "mean": [float(v) for v in stats["mean"]],
            "std": [float(v) for v in stats["std"]],
        },
        "crop_size": [int(v) for v in crop_size],
        "image_size": int(image_size),
        "scene": scene,
        "epoch": int(epoch),
        **extra,
    }


def is_torch_checkpoint(path) -> bool:
    """Return whether ``path`` looks like a file written by :func:`torch.save` (zip format).

    Cheap: reads the zip magic and the archive's central directory, never the tensors.

    Args:
        path: the file to test; a missing or unreadable one gives False.
    """
    try:
        with open(path, "rb") as fh:
            if fh.read(4) != b"PK\x03\x04":
                return False
            names = zipfile.ZipFile(fh).namelist()
    except (OSError, zipfile.BadZipFile, ValueError):
        return False
    roots = {n.split("/", 1)[0] for n in names}
    return len(roots) == 1 and f"{roots.pop()}/data.pkl" in names


def _torch_save(obj, tmp: Path) -> None:
    # Through a Python file object, so a failed write surfaces as the OSError (ENOSPC...)
    # chained to torch's RuntimeError instead of only "unexpected pos ...".
    with open(tmp, "wb") as fh:
        torch.save(obj, fh)


def atomic_save(obj, path) -> Path:
    """Save ``obj`` with torch.save to a temporary name, then rename it to ``path``.

    Temporary files of dead processes left in the folder (``.<name>.pt.tmp-<pid>.pt``, same
    suffix as ``path``) are removed first; a running writer's never are.

    Args:
        obj: what to save (a checkpoint dict: then its ``model`` weights must be finite).
        path: the file to write; an existing one must be a torch checkpoint.

    Raises:
        CheckpointError: ``obj`` is a checkpoint dict whose ``model`` weights are not all
            finite.
        HglocError: ``path`` exists and is not a torch checkpoint (it is never replaced).
        DiskFullError: no space left ("no space left on device: PATH ..."); ``path`` is
            left as it was and the temporary file removed.
    """
    path = Path(path)
    if isinstance(obj, Mapping) and isinstance(obj.get("model"), Mapping):
        assert_finite_state(obj["model"], f"{path}: the model")
    remove_stale_temps(path.parent, f"*{path.suffix}")  # what a killed writer left
    return atomic_write(
        path,
        lambda tmp: _torch_save(obj, tmp),
        is_ours=is_torch_checkpoint,
        what="a torch checkpoint",
    )


def load_checkpoint(path, map_location="cpu") -> dict:
    """Return the checkpoint dict at ``path``, checked for hgloc's format.

    Loaded with ``weights_only=True``; the normalisation stats are checked too.

    Args:
        path: the checkpoint file.
        map_location: as in :func:`torch.load`: where the tensors are loaded (the CPU).

    Raises:
        CheckpointError: the file is missing, corrupt, not an hgloc checkpoint, or of an
            unknown version.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:
        raise CheckpointError(
            f"{path}: not a readable hgloc checkpoint (corrupt, truncated, or not a "
            f"checkpoint); hgloc never unpickles arbitrary objects (here: {_unreadable(path, err)})"
        ) from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an hgloc checkpoint (no '{FORMAT}' format tag)")
    if ckpt.get("version") != VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {ckpt.get('version')} is not supported (expected {VERSION})"
        )
    missing = [k for k in _REQUIRED if k not in ckpt]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {', '.join(missing)}")
    _check_stats(path, ckpt["stats"])
    return ckpt


def _check_stats(path: Path, stats) -> None:
    """Refuse normalisation stats that no image can be normalised with (a damaged file)."""
    try:
        mean, std = [float(v) for v in stats["mean"]], [float(v) for v in stats["std"]]
    except (KeyError, TypeError, ValueError):
        mean, std = [], []
    usable = len(mean) == len(std) == 3 and all(math.isfinite(v) for v in mean + std)
    if not usable or min(std) <= 0:
        raise CheckpointError(
            f"{path}: its normalisation stats are unusable (mean and std must be 3 finite "
            f"values with std > 0)"
        )


_GLOBAL_RE = re.compile(r"Unsupported global: GLOBAL ([\w.]+)")


def _unreadable(path: Path, err: Exception) -> str:
    """Why ``torch.load`` failed, in hgloc's words (torch's advice to unpickle is left out)."""
    if isinstance(err, PermissionError):
        return "permission denied"
    if isinstance(err, OSError):
        return err.strerror or type(err).__name__
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as e:
        return e.strerror or type(e).__name__
    if not head:
        return "the file is empty"
    if head != b"PK\x03\x04":
        return "not a torch zip archive"
    if not is_torch_checkpoint(path):
        return "a zip file that is not a torch archive, or a truncated one"
    m = _GLOBAL_RE.search(str(err))
    if m:
        return f"it holds a pickled object of type {m[1]}, which is never loaded"
    return "the archive is damaged or holds more than tensors and plain values"


def model_from_checkpoint(ckpt: dict, path="checkpoint") -> torch.nn.Module:
    """Return the model a checkpoint describes, with its weights loaded, in eval mode.

    Args:
        ckpt: a loaded checkpoint dict (:func:`load_checkpoint`).
        path: the checkpoint's file, as the messages name it.

    Raises:
        CheckpointError: the model cannot be rebuilt, its weights do not fit it, or they are
            not all finite (a diverged run: see :func:`check_finite_weights`).
    """
    check_finite_weights(ckpt, path)

    try:
        model = model_from_config(ckpt["model_config"])
    except (ValueError, TypeError, KeyError) as err:
        raise CheckpointError(
            f"{path}: cannot rebuild its model {ckpt['model_config']}: {err}"
        ) from None
    try:
        model.load_state_dict(ckpt["model"])
    except RuntimeError as err:
        raise CheckpointError(
            f"{path}: weights do not match model {ckpt['model_config'].get('name')}: {err}"
        ) from None
    return model.eval()


def save_run_checkpoint(
    path,
    model,
    *,
    train_config: dict,
    stats: dict,
    crop_size,
    scene: str,
    epoch: int,
    epochs: int,
    best: float,
    selected_on: str,
    optimizer=None,
    scheduler=None,
    loss_fn=None,
    extra: dict | None = None,
    data: Mapping | None = None,
) -> Path:
    """Write a training run's checkpoint; with ``optimizer`` it is resumable (a ``last.pt``).

    Without optimiser state it is lean (``final.pt``, ``best.pt``): weights, data settings,
    ``epoch`` of ``epochs``, ``selected_on`` (``"end of schedule"`` or ``"validation: ..."``)
    and the best validation score so far (None when there is none).

    Args:
        path: the checkpoint file to write (:func:`atomic_save`).
        model: the model being trained (a DDP wrapper is unwrapped).
        train_config: the run's full configuration (``config.json``), plain types only.
        stats: the training images' ``mean`` and ``std`` (0..1 scale) and ``image_size``
            (the smaller image side, pixels).
        crop_size: ``(H, W)`` of the training crops, pixels.
        scene: the scene trained on.
        epoch: the number of epochs completed.
        epochs: the number of epochs the schedule has.
        best: the best validation score so far (lower is better); ``inf`` is recorded as None.
        selected_on: why this checkpoint was written: ``"end of schedule"`` or
            ``"validation: ..."``.
        optimizer: the optimiser; given, the checkpoint is resumable and ``scheduler``,
            ``loss_fn`` and the CPU RNG state are saved with it.
        scheduler: the learning-rate scheduler (with ``optimizer``).
        loss_fn: the loss module, whose state holds learned weights (with ``optimizer``).
        extra: more keys of plain types (the trainer's mid-epoch ``position``).
        data: what the checkpoint records of its data (:func:`data_description`), so that
            it is used without the data.

    Returns:
        ``path``.
    """
    ckpt = make_checkpoint(
        model,
        stats=stats,
        crop_size=list(crop_size),
        image_size=stats["image_size"],
        scene=scene,
        epoch=epoch,
        train_config=train_config,
        selected_on=selected_on,
        epochs=epochs,
        **dict(data or {}),
    )
    ckpt["best_val_score"] = best if math.isfinite(best) else None
    if optimizer is not None:
        ckpt["optimizer"] = optimizer.state_dict()
        ckpt["scheduler"] = scheduler.state_dict()
        ckpt["loss_state"] = loss_fn.state_dict()
        ckpt["rng"] = torch.get_rng_state()
    ckpt.update(extra or {})
    return atomic_save(ckpt, path)


def match_state_layout(opt: torch.optim.Optimizer) -> None:
    """Give every optimiser moment buffer its parameter's memory layout.

    ``load_state_dict`` keeps the saved tensors' strides, but the fused Adam kernel assumes
    each buffer has its parameter's layout (channels_last on CUDA, contiguous on CPU): a
    resume on the other kind of device would otherwise silently corrupt updates.

    Args:
        opt: the optimiser, after ``load_state_dict``; its state is changed in place.
    """
    for group in opt.param_groups:
        for p in group["params"]:
            state = opt.state.get(p, {})
            for k, v in state.items():
                if isinstance(v, torch.Tensor) and v.shape == p.shape:
                    state[k] = torch.empty_like(p).copy_(v)


def restore_training_state(path: Path, model, loss_fn, opt, sched, config) -> tuple[int, float]:
    """Load a ``last.pt`` into a run's objects; return ``(first epoch to run, best score)``.

    The resumed run's model, loss and validation split must be the checkpoint's; its
    schedule (a resumed run may extend ``epochs``), learning rate and weight decay apply
    from here on.

    Args:
        path: the run's ``last.pt``.
        model: the run's freshly built model (unwrapped), whose ``config`` must equal the
            checkpoint's.
        loss_fn: the run's loss module.
        opt: the run's optimiser.
        sched: the run's ``MultiStepLR`` scheduler; its milestones are reset to ``config``'s.
        config: the resumed run's :class:`~hgloc.training.train.TrainConfig`.

    Raises:
        CheckpointError: no file, no optimiser state, or a checkpoint of another run.
    """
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
    match_state_layout(opt)
    done = int(ckpt["epoch"])
    # The schedule follows this run's configuration: reapply its milestones, multiplying
    # the way MultiStepLR does so the lr is bit-identical to an uninterrupted run's.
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
