"""Self-describing checkpoints: model config, weights, normalisation stats and crop size.

A checkpoint is a plain dict saved with :func:`torch.save` and always loaded with
``torch.load(..., weights_only=True)``, so opening one never runs pickled code.
"""

from __future__ import annotations

from pathlib import Path

import torch

from hgloc import __version__
from hgloc.errors import CheckpointError
from hgloc.utils import atomic_write

FORMAT = "hgloc-checkpoint"
VERSION = 1
_REQUIRED = ("model_config", "model", "stats", "crop_size", "image_size")


def _unwrap(model: torch.nn.Module) -> torch.nn.Module:
    return model.module if hasattr(model, "module") else model


def make_checkpoint(
    model, *, stats: dict, crop_size, scene: str, epoch: int, image_size: int = 256, **extra
) -> dict:
    """Return the checkpoint dict of ``model`` (its ``config`` and weights) plus its data settings."""
    model = _unwrap(model)
    return {
        "format": FORMAT,
        "version": VERSION,
        "hgloc_version": __version__,
        "model_config": dict(model.config),
        "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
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


def atomic_save(obj, path) -> Path:
    """Save ``obj`` with torch.save to a temporary name, then rename it to ``path``."""
    return atomic_write(path, lambda tmp: torch.save(obj, tmp))


def load_checkpoint(path, map_location="cpu") -> dict:
    """Return the checkpoint dict at ``path``, checked for hgloc's format.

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
            f"{path}: not a readable checkpoint (corrupt or truncated?): {err}"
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
    return ckpt


def model_from_checkpoint(ckpt: dict, path="checkpoint") -> torch.nn.Module:
    """Return the model a checkpoint describes, with its weights loaded, in eval mode."""
    from hgloc.models import model_from_config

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
