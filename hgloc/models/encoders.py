"""The encoder registry: every backbone a preset can take, by name (timm's ``@register_model``).

An encoder is an ``nn.Module`` whose ``forward(image_B3HW)`` returns its four stages' maps at
strides 4, 8, 16 and 32, with the attributes ``out_channels`` (the four widths, which the
hourglass decoder's skips follow) and ``strides``. Registered:

- ``resnet18``, ``resnet34`` (the paper's, the default), ``resnet50``: torchvision's
  (:class:`~hgloc.models.encoder.ResNetEncoder`);
- ``timm:NAME``: any timm backbone with ``features_only`` (the optional ``timm`` extra,
  :class:`~hgloc.models.timm_encoder.TimmEncoder`).

Adding one is a module and its registration::

    @register_encoder("mynet", "my backbone, 4 stages", channels=(32, 64, 128, 256))
    def mynet(weights, warn):
        return MyNet(weights)          # forward -> 4 maps, attributes out_channels, strides

Modules named in the environment variable ``HGLOC_PLUGINS`` (comma-separated) are imported
before the registry is first read, so an encoder registered outside hgloc (a user's package,
the test suite's tiny encoder) is known in every process, ``hgloc eval`` and ``torchrun``
children included. A name read from a checkpoint never imports anything.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from hgloc.core.lazy import load_plugins
from hgloc.models.encoder import RESNETS, ResNetEncoder
from hgloc.models.timm_encoder import TimmEncoder

__all__ = [
    "ENCODERS",
    "ENCODER_FAMILIES",
    "EncoderEntry",
    "build_encoder",
    "check_encoder",
    "describe_encoders",
    "encoder_names",
    "register_encoder",
    "register_encoder_family",
]

#: ``(weights, warn) -> encoder``; ``weights`` is ``"imagenet"``, ``None`` or a path.
Factory = Callable[[Any, bool], nn.Module]


@dataclass(frozen=True)
class EncoderEntry:
    """A registered encoder.

    Args:
        name: the registry key (``--encoder NAME``).
        description: one line for ``hgloc models``.
        build: ``(weights, warn) -> encoder module``.
        channels: the widths of its four stages, when known without building it.
    """

    name: str
    description: str
    build: Factory = field(repr=False)
    channels: tuple[int, ...] | None = None


#: The one registry of named encoders: name -> :class:`EncoderEntry`.
ENCODERS: dict[str, EncoderEntry] = {}
#: Prefixed names (``timm:NAME``): prefix -> ``(NAME, weights, warn) -> encoder``.
ENCODER_FAMILIES: dict[str, Callable[[str, Any, bool], nn.Module]] = {}


def register_encoder(
    name: str, description: str, channels: Sequence[int] | None = None
) -> Callable[[Factory], Factory]:
    """Return a decorator that registers a factory ``(weights, warn) -> encoder`` as ``name``.

    Args:
        name: the new encoder's name; must be new and contain no ``:``.
        description: one line for ``hgloc models``.
        channels: its four stage widths, if known (else read from a built encoder).

    Raises:
        ValueError: the name is taken or malformed.
    """
    if name in ENCODERS or ":" in name or not name:
        raise ValueError(f"encoder name {name!r} is already registered or not a plain name")

    def decorator(factory: Factory) -> Factory:
        ENCODERS[name] = EncoderEntry(name, description, factory, channels and tuple(channels))
        return factory

    return decorator


def register_encoder_family(prefix: str, factory: Callable[[str, Any, bool], nn.Module]) -> None:
    """Register the names ``<prefix>:NAME``, built by ``factory(NAME, weights, warn)``.

    Args:
        prefix: the family's name before the colon (``"timm"``); must be new.
        factory: builds the encoder ``NAME`` with ``weights`` (``"imagenet"``, ``None`` or a
            path) and ``warn`` (as for :func:`register_encoder`'s factories).

    Raises:
        ValueError: the prefix is taken.
    """
    if prefix in ENCODER_FAMILIES:
        raise ValueError(f"encoder family {prefix!r} is already registered")
    ENCODER_FAMILIES[prefix] = factory


def encoder_names() -> list[str]:
    """Return the registered encoder names and the families as ``prefix:NAME``."""
    load_plugins()
    return [*ENCODERS, *(f"{prefix}:NAME" for prefix in ENCODER_FAMILIES)]


def check_encoder(option: str, value: Any) -> str:
    """Return ``value`` if it names an encoder, else raise naming ``option`` and the valid ones.

    Args:
        option: the setting, as the message names it (``"--encoder"``, ``"encoder"``).
        value: the value to check: a registered name or ``prefix:NAME`` of a family.

    Raises:
        ValueError: not a string, or neither a registered name nor ``prefix:NAME``.
    """
    load_plugins()
    if isinstance(value, str):
        prefix, sep, rest = value.partition(":")
        if value in ENCODERS or (sep and rest and prefix in ENCODER_FAMILIES):
            return value
    raise ValueError(
        f"{option}={value!r} is not a registered encoder; choose one of "
        f"{', '.join(encoder_names())}"
    )


def build_encoder(name: str, weights: Any = None, warn: bool = True) -> nn.Module:
    """Return a new encoder ``name`` with ``weights`` (``"imagenet"``, ``None`` or a path).

    Args:
        name: a registered encoder name or ``prefix:NAME`` (:func:`encoder_names`).
        weights: ``"imagenet"``, ``None`` (random initialisation) or the path of a state dict.
        warn: warn when the encoder is initialised randomly; False when a checkpoint's
            weights are loaded into it afterwards.

    Raises:
        ValueError: an unknown name (the message lists the valid ones).
        CheckpointError: the weights are unavailable or do not fit.
        HglocError: a family's package is missing (``timm:`` without timm installed).
    """
    check_encoder("encoder", name)
    if name in ENCODERS:
        return ENCODERS[name].build(weights, warn)
    prefix, _, rest = name.partition(":")
    return ENCODER_FAMILIES[prefix](rest, weights, warn)


def describe_encoders() -> list[dict[str, Any]]:
    """Return one JSON-able row per registered encoder: name, stage channels, parameters.

    Built on the ``meta`` device (instant, no weights); the families are listed by their
    ``prefix:NAME`` form with no sizes.
    """
    load_plugins()
    rows = []
    for name, entry in ENCODERS.items():
        with torch.device("meta"), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            encoder = entry.build(None, False)
        rows.append(
            {
                "name": name,
                "channels": list(encoder.out_channels),
                "parameters": sum(p.numel() for p in encoder.parameters()),
                "description": entry.description,
            }
        )
    for prefix in ENCODER_FAMILIES:
        rows.append(
            {
                "name": f"{prefix}:NAME",
                "channels": None,
                "parameters": None,
                "description": f"any {prefix} backbone with 4 stages at strides 4-32",
            }
        )
    return rows


def _register_resnet(arch: str) -> None:
    channels = RESNETS[arch][2]
    paper = " (the paper's)" if arch == "resnet34" else ""
    register_encoder(arch, f"torchvision {arch}{paper}, stages {channels}", channels)(
        lambda weights, warn: ResNetEncoder(arch, weights, warn)
    )


for _arch_name in RESNETS:
    _register_resnet(_arch_name)


register_encoder_family("timm", TimmEncoder)
