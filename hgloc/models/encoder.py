"""torchvision ResNet encoders: ResNet18/34/50 without ``avgpool`` and ``fc`` (paper, Table 2).

The encoder returns the outputs of its four residual stages, which feed the decoder's skip
connections. At a ``224 x 224`` input ResNet34's are ``64x56x56``, ``128x28x28``,
``256x14x14`` and ``512x7x7`` (strides 4, 8, 16 and 32); ResNet18 has the same widths,
ResNet50 four times them (256, 512, 1024, 2048: :data:`RESNETS`).

Weights (``weights=``):

- ``"imagenet"``: torchvision's ``ResNet<N>_Weights.IMAGENET1K_V1``, read from torch.hub's
  cache (``torch.hub.get_dir()/checkpoints/resnet34-b627a593.pth`` for ResNet34, i.e. under
  ``$TORCH_HOME``). When the file is not cached, torchvision is asked to download it; if that
  fails (offline) a :class:`~hgloc.core.errors.CheckpointError` names the expected file and the
  alternatives.
- a path: a state dict saved with ``torch.save`` -- a plain torchvision ResNet state dict of
  the same depth (``fc.*`` keys are ignored), this encoder's own, or a whole hgloc model's
  (keys prefixed ``encoder.``; the other keys are ignored).
- ``None``: random initialisation (torchvision's), with a warning unless ``warn=False``.

The encoders are registered by name in :mod:`hgloc.models.encoders`.
"""

from __future__ import annotations

import os
import pickle
import warnings
from collections.abc import Mapping
from pathlib import Path
from urllib.parse import urlparse

import torch
from torch import nn
from torchvision.models import (
    ResNet18_Weights,
    ResNet34_Weights,
    ResNet50_Weights,
    resnet18,
    resnet34,
    resnet50,
)

from hgloc.core.errors import CheckpointError

__all__ = [
    "RESNETS",
    "STAGE_STRIDES",
    "ResNetEncoder",
    "imagenet_cache_path",
    "load_encoder_state_dict",
]

#: Downsampling factor of each stage's output relative to the input image.
STAGE_STRIDES: tuple[int, int, int, int] = (4, 8, 16, 32)

#: torchvision ResNet name -> (constructor, ImageNet weights, channels of the four stages).
RESNETS = {
    "resnet18": (resnet18, ResNet18_Weights.IMAGENET1K_V1, (64, 128, 256, 512)),
    "resnet34": (resnet34, ResNet34_Weights.IMAGENET1K_V1, (64, 128, 256, 512)),
    "resnet50": (resnet50, ResNet50_Weights.IMAGENET1K_V1, (256, 512, 1024, 2048)),
}

_LAYERS = ("conv1", "bn1", "relu", "maxpool", "layer1", "layer2", "layer3", "layer4")
_DROPPED_PREFIXES = ("fc.",)


def _arch(arch: str) -> tuple:
    if arch not in RESNETS:
        raise ValueError(f"unknown torchvision ResNet {arch!r}; valid: {', '.join(RESNETS)}")
    return RESNETS[arch]


def imagenet_cache_path(arch: str = "resnet34") -> Path:
    """Return where torch.hub caches torchvision's ImageNet weights of ResNet ``arch``.

    ``torch.hub.get_dir()/checkpoints/<file name of ResNet<N>_Weights.IMAGENET1K_V1.url>``,
    which follows ``$TORCH_HOME`` (default ``~/.cache/torch``).

    Args:
        arch: ``resnet18``, ``resnet34`` (the paper's) or ``resnet50``.
    """
    file_name = os.path.basename(urlparse(_arch(arch)[1].url).path)
    return Path(torch.hub.get_dir()) / "checkpoints" / file_name


def _download_imagenet_state_dict(arch: str) -> dict[str, torch.Tensor]:
    # A separate function so that tests can simulate being offline without a network call.
    return _arch(arch)[1].get_state_dict(progress=True)


def _imagenet_state_dict(arch: str) -> dict[str, torch.Tensor]:
    path = imagenet_cache_path(arch)
    if path.is_file():
        return _read_state_dict(path)
    url = _arch(arch)[1].url
    try:
        return _download_imagenet_state_dict(arch)
    except Exception as exc:  # offline, proxy, disk full: all end the same way for the user
        raise CheckpointError(
            f"ImageNet weights for {arch} are not cached at {path} and could not be "
            f"downloaded from {url} ({type(exc).__name__}: {exc}). Either place "
            f"that file there (set TORCH_HOME to choose the cache folder), pass "
            f"weights=<path to a {arch} state dict>, or pass weights=None for a random "
            f"initialisation (accuracy on real data needs pretrained weights)."
        ) from exc


def _read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: encoder weights file not found") from None
    except IsADirectoryError:
        raise CheckpointError(f"{path}: is a folder, not an encoder weights file") from None
    except Exception as exc:  # torch's text advises weights_only=False: never pass that on
        unpickling = isinstance(exc, pickle.UnpicklingError) or "weights_only" in str(exc)
        why = (
            "holds objects other than tensors (only plain state dicts of tensors are read; "
            "hgloc never unpickles code)"
            if unpickling
            else "is not a readable PyTorch state dict (corrupt, truncated or another format)"
        )
        raise CheckpointError(f"encoder weights {path}: {why}") from None
    # Accept a training checkpoint that nests its state dict.
    for key in ("state_dict", "model"):
        if isinstance(obj, Mapping) and isinstance(obj.get(key), Mapping):
            obj = obj[key]
    if not isinstance(obj, Mapping) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise CheckpointError(
            f"{path} does not hold a state dict (a mapping of names to tensors); "
            f"got {type(obj).__name__}"
        )
    return dict(obj)


def _encoder_keys(state_dict: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Strip an ``encoder.`` prefix (whole-model state dicts) and drop the classifier."""
    if any(k.startswith("encoder.") for k in state_dict):
        state_dict = {
            k[len("encoder.") :]: v for k, v in state_dict.items() if k.startswith("encoder.")
        }
    return {k: v for k, v in state_dict.items() if not k.startswith(_DROPPED_PREFIXES)}


def load_encoder_state_dict(
    encoder: nn.Module, state_dict: Mapping[str, torch.Tensor], source: str, what: str = "ResNet34"
) -> None:
    """Copy ``state_dict`` into ``encoder``; raise :class:`CheckpointError` naming ``source``.

    Args:
        encoder: the encoder to fill.
        state_dict: the encoder's state dict (for a ResNet: torchvision's), optionally
            prefixed ``encoder.``.
        source: the file (or description) the weights came from, for error messages.
        what: the encoder's name in the message (``"resnet18"``...).
    """
    weights = _encoder_keys(state_dict)
    own = encoder.state_dict()
    missing = sorted(set(own) - set(weights))
    unexpected = sorted(set(weights) - set(own))
    wrong = sorted(k for k in set(own) & set(weights) if own[k].shape != weights[k].shape)
    if missing or unexpected or wrong:
        parts = []
        for label, keys in (("missing", missing), ("unexpected", unexpected), ("shape", wrong)):
            if keys:
                shown = ", ".join(keys[:5]) + (
                    f", ... ({len(keys)} in all)" if len(keys) > 5 else ""
                )
                parts.append(f"{label} keys: {shown}")
        raise CheckpointError(
            f"{source} is not a {what} state dict (plain or with an 'encoder.' prefix): "
            + "; ".join(parts)
        )
    encoder.load_state_dict(weights, strict=True)


def _random_init_warning(what: str) -> None:
    warnings.warn(
        f"{what} encoder initialised randomly (weights=None); accuracy on real data needs "
        "pretrained weights (weights='imagenet' or a state dict path).",
        UserWarning,
        stacklevel=4,
    )


def read_weights_file(weights: str | os.PathLike, what: str) -> dict[str, torch.Tensor]:
    """Return the state dict in the file ``weights`` (tensors only, never unpickled code).

    Args:
        weights: the path given as ``weights=`` / ``--encoder-weights``.
        what: the encoder's name, for the message.

    Raises:
        CheckpointError: the file is missing or holds no state dict.
    """
    path = Path(weights)
    if not path.is_file():
        raise CheckpointError(
            f"encoder weights file {path} does not exist; pass weights='imagenet', "
            f"weights=None or the path of a {what} state dict"
        )
    return _read_state_dict(path)


class ResNetEncoder(nn.Module):
    """A torchvision ResNet without ``avgpool`` and ``fc``, returning its four stages' outputs.

    Parameter names match torchvision's (``conv1.weight``, ``layer1.0...``), so its state
    dicts load directly.

    Attributes:
        out_channels: channels of the four stages (:data:`RESNETS`).
        strides: :data:`STAGE_STRIDES`.
    """

    strides = STAGE_STRIDES

    def __init__(
        self,
        arch: str = "resnet34",
        weights: str | os.PathLike | None = "imagenet",
        warn: bool = True,
    ) -> None:
        """Build the encoder and load its weights.

        Args:
            arch: ``resnet18``, ``resnet34`` (the paper's) or ``resnet50``.
            weights: ``"imagenet"``, ``None`` or a path to a state dict (see the module
                docstring).
            warn: warn when ``weights`` is ``None`` (builders pass ``False`` when a
                checkpoint's state dict is loaded afterwards).

        Raises:
            CheckpointError: the ImageNet weights are unavailable or a weights file does not
                fit.
        """
        super().__init__()
        build, _, channels = _arch(arch)
        self.out_channels = channels
        net = build(weights=None)
        for name in _LAYERS:
            setattr(self, name, getattr(net, name))
        if weights is None:
            if warn:
                _random_init_warning(arch)
        elif isinstance(weights, str) and weights == "imagenet":
            state = _imagenet_state_dict(arch)
            load_encoder_state_dict(self, state, str(imagenet_cache_path(arch)), arch)
        else:
            load_encoder_state_dict(self, read_weights_file(weights, arch), str(weights), arch)

    def forward(self, image_B3HW: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Return the four stage outputs for a batch of images.

        Args:
            image_B3HW: float images ``(B, 3, H, W)``, normalised.

        Returns:
            ``(stage1, stage2, stage3, stage4)`` of shapes ``(B, C1, H/4, W/4)``,
            ``(B, C2, H/8, W/8)``, ``(B, C3, H/16, W/16)``, ``(B, C4, H/32, W/32)`` with
            ``out_channels`` ``(C1, C2, C3, C4)`` (sizes rounded up when ``H``, ``W`` are not
            multiples of 32).
        """
        x = self.maxpool(self.relu(self.bn1(self.conv1(image_B3HW))))
        s1 = self.layer1(x)
        s2 = self.layer2(s1)
        s3 = self.layer3(s2)
        s4 = self.layer4(s3)
        return s1, s2, s3, s4
