"""``--encoder timm:NAME``: any timm backbone with ``features_only``, as a four-stage encoder.

timm is an optional extra (``pip install 'hgloc[timm]'``), imported only when such an encoder
is built. The stages are timm's feature maps at strides 4, 8, 16 and 32 (the last map of each
stride, from ``feature_info.reduction()``); their widths (``feature_info.channels()``) are the
encoder's ``out_channels``, which the hourglass decoder's skips follow.

Weights are never downloaded:

- ``"imagenet"``: the model's default pretrained weights, if they are in the user's caches
  already (the Hugging Face hub cache, ``$HF_HOME``, for ``hf_hub_id`` weights; torch.hub's
  ``checkpoints/`` folder for ``url`` weights); otherwise a
  :class:`~hgloc.core.errors.CheckpointError` says how to get them.
- a path: a timm state dict of the same model (``.safetensors``, or ``.pth`` read with
  ``weights_only=True``); timm drops the classifier and adapts it.
- ``None``: random initialisation (``pretrained=False``).
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import torch
from torch import nn

from hgloc.core.errors import CheckpointError, HglocError

__all__ = ["STRIDES", "TimmEncoder", "cached_pretrained_file"]

#: The strides the hourglass decoder needs, one stage each.
STRIDES: tuple[int, int, int, int] = (4, 8, 16, 32)


def _timm():
    try:
        import timm
    except ImportError:
        raise HglocError(
            "--encoder timm:NAME needs the timm package: pip install 'hgloc[timm]'"
        ) from None
    return timm


def cached_pretrained_file(name: str) -> Path | None:
    """Return the cached file of timm model ``name``'s default pretrained weights, or None.

    Looks in the Hugging Face hub cache (``hf_hub_id`` weights, ``model.safetensors`` or
    ``pytorch_model.bin``) and in torch.hub's ``checkpoints/`` (``url`` weights); downloads
    nothing.

    Args:
        name: a timm model name (``convnext_tiny``); None is returned for a model timm has no
            pretrained config for.

    Raises:
        HglocError: timm is not installed.
    """
    cfg = _timm().models.get_pretrained_cfg(name)
    if cfg is None:
        return None
    if cfg.hf_hub_id:
        from huggingface_hub import try_to_load_from_cache

        repo = cfg.hf_hub_id.split("@")[0]
        for file_name in ("model.safetensors", "pytorch_model.bin"):
            found = try_to_load_from_cache(repo, file_name)
            if isinstance(found, str) and os.path.isfile(found):
                return Path(found)
    if cfg.url:
        path = Path(torch.hub.get_dir()) / "checkpoints" / os.path.basename(urlparse(cfg.url).path)
        if path.is_file():
            return path
    return None


def _weights_file(name: str, weights: Any) -> Path | None:
    """The file to load for ``weights``, or None for a random initialisation."""
    if weights is None:
        return None
    if isinstance(weights, str) and weights == "imagenet":
        found = cached_pretrained_file(name)
        if found is None:
            raise CheckpointError(
                f"ImageNet weights for timm:{name} are not in the Hugging Face or torch.hub "
                f"cache, and hgloc never downloads them silently. Fetch them once on a "
                f"machine with internet (python -c \"import timm; timm.create_model('{name}', "
                f'pretrained=True)"), pass --encoder-weights FILE (a timm state dict), or '
                f"--encoder-weights none for a random initialisation."
            )
        return found
    path = Path(weights)
    if not path.is_file():
        raise CheckpointError(
            f"encoder weights file {path} does not exist; pass 'imagenet', none or the path of "
            f"a timm:{name} state dict"
        )
    return path


def _stage_indices(name: str, reductions: list[int]) -> tuple[int, ...]:
    """The index of the last feature map at each of :data:`STRIDES`."""
    picked = []
    for stride in STRIDES:
        at = [i for i, r in enumerate(reductions) if r == stride]
        if not at:
            raise ValueError(
                f"timm:{name} has feature maps at strides {reductions}; the hourglass "
                f"encoder needs one at each of {', '.join(map(str, STRIDES))}"
            )
        picked.append(at[-1])
    return tuple(picked)


def _create(name: str, **kwargs) -> nn.Module:
    timm = _timm()
    try:
        return timm.create_model(name, features_only=True, **kwargs)
    except RuntimeError as err:
        if "Unknown model" in str(err):
            raise ValueError(
                f'timm has no model {name!r} (python -c "import timm; '
                f"print(timm.list_models('*{name[:6]}*'))\" lists names)"
            ) from None
        raise ValueError(f"timm:{name} cannot be built with features_only: {err}") from None


class TimmEncoder(nn.Module):
    """A timm backbone's feature maps at strides 4, 8, 16 and 32.

    Attributes:
        out_channels: widths of the four stages (timm's ``feature_info.channels()``).
        strides: :data:`STRIDES`.
    """

    strides = STRIDES

    def __init__(self, name: str, weights: Any = None, warn: bool = True) -> None:
        """Build the backbone with ``features_only`` and load its weights.

        Args:
            name: a timm model name (``resnet18``, ``efficientnet_b0``, ``convnext_tiny`` ...).
            weights: ``"imagenet"`` (from the caches only), ``None`` or a state-dict path.
            warn: warn when ``weights`` is ``None``.

        Raises:
            HglocError: timm is not installed.
            ValueError: an unknown model, or one without a map at each stride.
            CheckpointError: the weights are not cached or do not fit.
        """
        super().__init__()
        with torch.device("meta"):  # discovers the feature maps without allocating them
            probe = _create(name, pretrained=False)
        indices = _stage_indices(name, probe.feature_info.reduction())
        file = _weights_file(name, weights)
        if file is None:
            self.body = _create(name, pretrained=False, out_indices=indices)
            if warn:
                warnings.warn(
                    f"timm:{name} encoder initialised randomly (weights=None); accuracy on real "
                    "data needs pretrained weights.",
                    UserWarning,
                    stacklevel=2,
                )
        else:
            overlay = {"file": str(file)}
            try:
                self.body = _create(
                    name, pretrained=True, out_indices=indices, pretrained_cfg_overlay=overlay
                )
            except (ValueError, RuntimeError, KeyError, OSError, AssertionError) as err:
                raise CheckpointError(
                    f"encoder weights {file} do not fit timm:{name}: {str(err)[:300]}"
                ) from None
        self.out_channels = tuple(self.body.feature_info.channels())

    def forward(self, image_B3HW: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Return the four maps ``(B, C_i, H/s_i, W/s_i)`` for ``s_i`` in 4, 8, 16, 32.

        Args:
            image_B3HW: float images ``(B, 3, H, W)``, normalised.
        """
        return tuple(self.body(image_B3HW))
