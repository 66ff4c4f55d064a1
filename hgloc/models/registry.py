"""The model registry: named presets, ``build_model`` and self-describing configs.

The network itself is :class:`hgloc.models.pose.PoseModel`; this module only knows how
to assemble one from a preset name and options. Every preset takes an ``encoder`` option
(``resnet34`` by default, the paper's; any name of :mod:`hgloc.models.encoders`), so a
model's config records its encoder and a checkpoint without that key (before hgloc 0.3)
rebuilds a ResNet34.

One dict, :data:`PRESETS`, maps a preset name to its defaults and builder; train, eval, the
CLI and the recipes all go through it. Every built model carries ``model.config``, a plain
JSON-able dict ``{"name": preset, **resolved options}`` that :func:`model_from_config`
turns back into the same architecture (checkpoints store it beside the state dict).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from hgloc.core.options import check_positive
from hgloc.models.decoder import FUSIONS, HourglassDecoder
from hgloc.models.encoders import build_encoder, check_encoder
from hgloc.models.heads import HEADS, ConvHead, GlobalPoolHead, PoseRegressor, SPPHead
from hgloc.models.pose import PoseModel
from hgloc.paper import CROP_SIZE, DROPOUT, HIDDEN

__all__ = [
    "PRESETS",
    "Preset",
    "build_model",
    "count_parameters",
    "describe_presets",
    "list_presets",
    "model_from_config",
    "register_preset",
    "resolve_options",
]


Builder = Callable[[dict[str, Any], nn.Module], PoseModel]
#: ``(option name, value) -> canonical JSON-able value``, raising ValueError naming the option.
Validator = Callable[[str, Any], Any]


@dataclass(frozen=True)
class Preset:
    """A named architecture: every option it accepts with its default, and its builder.

    Args:
        name: the registry key.
        description: one line for ``hgloc models``.
        defaults: option name -> default; the options a preset accepts are exactly these keys.
        build: ``(resolved options, encoder) -> PoseModel``.
        input_multiple: ``input_size`` must be a multiple of it (32 where skips must align).
        validators: checks of options the shared ones (:data:`VALIDATORS`) lack, or that
            replace them for this preset.
    """

    name: str
    description: str
    defaults: Mapping[str, Any]
    build: Builder = field(repr=False)
    input_multiple: int = 1
    validators: Mapping[str, Validator] = field(default_factory=dict, repr=False)

    def validator(self, option: str) -> Validator:
        """Return the check of ``option`` (its own, else the shared one).

        Args:
            option: an option name of the preset (``"fusion"``).

        Raises:
            ValueError: ``option`` has no validator (the message names the ones that have).
        """
        check = self.validators.get(option) or VALIDATORS.get(option)
        if check is None:
            known = sorted({*VALIDATORS, *self.validators})
            raise ValueError(
                f"preset {self.name!r}: option {option!r} has no validator; options with "
                f"one: {', '.join(known)}"
            )
        return check


#: The one registry: preset name -> :class:`Preset`.
PRESETS: dict[str, Preset] = {}


def register_preset(preset: Preset) -> Preset:
    """Add ``preset`` to :data:`PRESETS` and return it.

    Args:
        preset: the new preset; its name must be new and each of its options must have a
            validator (its own or one of :data:`VALIDATORS`).

    Raises:
        ValueError: the name is taken, or an option has no validator (the message names it
            and the options that have one).
    """
    if preset.name in PRESETS:
        raise ValueError(f"preset {preset.name!r} is already registered")
    unchecked = sorted(set(preset.defaults) - set(VALIDATORS) - set(preset.validators))
    if unchecked:
        raise ValueError(
            f"preset {preset.name!r}: option(s) {', '.join(unchecked)} have no validator; "
            f"give one in Preset(validators=...) (shared validators: {', '.join(VALIDATORS)})"
        )
    PRESETS[preset.name] = preset
    return preset


# ---- option validation: each returns the JSON-able canonical value --------------------------


def _choice(valid: Sequence[str]) -> Callable[[str, Any], str]:
    def check(name: str, value: Any) -> str:
        if value not in valid:
            raise ValueError(f"{name}={value!r} is not valid; choose one of {', '.join(valid)}")
        return value

    return check


def _positive_ints(name: str, value: Any, length: int | None = None) -> list[int]:
    values = [value] * (length or 1) if isinstance(value, int) else list(value)
    ok = values and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in values)
    if not ok or (length is not None and len(values) != length):
        what = f"{length} positive integers" if length else "positive integers"
        raise ValueError(f"{name} must be {what}, got {value!r}")
    return values


def _input_size(name: str, value: Any) -> list[int]:
    return _positive_ints(name, value, length=2)


def _spp_levels(name: str, value: Any) -> list[int]:
    return _positive_ints(name, value)


def _hidden(name: str, value: Any) -> int:
    check_positive(name, value)
    return value


def _dropout(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < 1:
        raise ValueError(f"{name} must be a probability in [0, 1), got {value!r}")
    return float(value)


def _weights(name: str, value: Any) -> str | None:
    if value is None or (isinstance(value, str) and value.lower() == "none"):
        return None
    if isinstance(value, (str, os.PathLike)):
        return "imagenet" if value == "imagenet" else os.fspath(value)
    raise ValueError(f"{name} must be 'imagenet', None or a path, got {value!r}")


#: The checks of the options the built-in presets share: option -> :data:`Validator`.
VALIDATORS: dict[str, Validator] = {
    "encoder": check_encoder,
    "fusion": _choice(FUSIONS),
    "head": _choice(HEADS),
    "spp_levels": _spp_levels,
    "dropout": _dropout,
    "hidden": _hidden,
    "weights": _weights,
    "input_size": _input_size,
}


def _resolve(name: str, options: Mapping[str, Any]) -> tuple[Preset, dict[str, Any]]:
    if name not in PRESETS:
        raise ValueError(f"unknown model preset {name!r}; valid presets: {', '.join(PRESETS)}")
    preset = PRESETS[name]
    unknown = sorted(set(options) - set(preset.defaults))
    if unknown:
        raise ValueError(
            f"unknown option(s) {', '.join(unknown)} for preset {name!r}; "
            f"valid options: {', '.join(sorted(preset.defaults))}"
        )
    merged = {**preset.defaults, **options}
    config = {key: preset.validator(key)(key, merged[key]) for key in sorted(merged)}
    if any(side % preset.input_multiple for side in config["input_size"]):
        raise ValueError(
            f"input_size={config['input_size']} must be multiples of {preset.input_multiple} "
            f"for preset {name!r} (its skip connections must align), e.g. 224 or 256"
        )
    return preset, config


def resolve_options(name: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """Return the options a model of preset ``name`` would be built with, checked, building nothing.

    Args:
        name: a registered preset.
        options: as :func:`build_model`'s keyword options.

    Returns:
        Every option of the preset (its defaults merged under ``options``), canonical.

    Raises:
        ValueError: unknown preset or option, or an invalid value (the message lists the
            valid ones).
    """
    return _resolve(name, options)[1]


def _build(name: str, options: Mapping[str, Any], encoder_weights: Any, warn: bool) -> PoseModel:
    preset, config = _resolve(name, options)
    encoder = build_encoder(config["encoder"], encoder_weights(config), warn=warn)
    model = preset.build(config, encoder)
    model.config = {"name": name, **config}
    return model


def build_model(name: str, **options: Any) -> PoseModel:
    """Return a new model of preset ``name`` with ``options`` merged over its defaults.

    Args:
        name: one of :func:`list_presets` (``resnet34-pose``, ``hourglass-pose``,
            ``hourglasssum-pose``).
        **options: ``encoder`` (``"resnet34"`` default, ``resnet18``, ``resnet50``,
            ``timm:NAME``: :mod:`hgloc.models.encoders`), ``weights`` (``"imagenet"``
            default, ``None`` or a state dict path), ``dropout`` (0.5), ``hidden`` (2048),
            ``input_size`` ``(H, W)`` (224, 224); the
            hourglass presets also take ``fusion`` (``none|concat|sum``), ``head``
            (``conv|spp``) and ``spp_levels`` ((1, 2, 4)).

    Raises:
        ValueError: unknown preset or option, or an invalid value (the message lists the
            valid ones).
        CheckpointError: the encoder weights are unavailable (see
            :class:`~hgloc.models.encoder.ResNetEncoder`).

    Example:
        >>> model = build_model("hourglasssum-pose", weights=None, head="spp")  # doctest: +SKIP
    """
    return _build(name, options, encoder_weights=lambda cfg: cfg["weights"], warn=True)


def model_from_config(config: Mapping[str, Any], weights: Any = None) -> PoseModel:
    """Return a fresh model with the architecture that ``config`` (a ``model.config``) describes.

    Args:
        config: ``{"name": preset, **options}``, e.g. read back from a checkpoint.
        weights: encoder weights to load now; ``None`` (default) initialises the encoder
            randomly and silently, since a checkpoint's state dict is loaded afterwards.
            ``model.config["weights"]`` keeps the value recorded in ``config`` unless
            ``weights`` is given.

    Raises:
        ValueError: ``config`` has no ``name``, or an unknown preset or option.
    """
    if "name" not in config:
        raise ValueError(f"model config has no 'name' key (a preset): {dict(config)!r}")
    options = {k: v for k, v in config.items() if k != "name"}
    if weights is not None:
        options["weights"] = weights
    return _build(
        config["name"],
        options,
        encoder_weights=lambda cfg: None if weights is None else cfg["weights"],
        warn=False,
    )


def list_presets() -> list[str]:
    """Return the registered preset names, in registration order."""
    return list(PRESETS)


def count_parameters(model: nn.Module, trainable_only: bool = False) -> int:
    """Return the number of parameters (elements) of ``model``.

    Args:
        model: any module (on the ``meta`` device too).
        trainable_only: count only the parameters with ``requires_grad``.
    """
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)


def describe_presets(input_size: Sequence[int] = (224, 224)) -> list[dict[str, Any]]:
    """Return one JSON-able row per preset: name, fusion, head, parameters, description.

    Models are built on the ``meta`` device, so this is instant and allocates no weights.

    Args:
        input_size: ``(H, W)`` pixels the presets with an ``input_size`` option are built
            for (the conv head's parameter count depends on it).
    """
    rows = []
    for name, preset in PRESETS.items():
        options = {"input_size": input_size} if "input_size" in preset.defaults else {}
        with torch.device("meta"):
            model = model_from_config({"name": name, **options})
        rows.append(
            {
                "name": name,
                "fusion": model.config.get("fusion"),
                "head": model.config.get("head", "avgpool"),
                "parameters": count_parameters(model),
                "description": preset.description,
            }
        )
    return rows


# ---- presets ---------------------------------------------------------------------------------

_COMMON = {
    "encoder": "resnet34",
    "weights": "imagenet",
    "dropout": DROPOUT,
    "hidden": HIDDEN,
    "input_size": (CROP_SIZE, CROP_SIZE),
}


def _build_resnet_pose(config: dict[str, Any], encoder: nn.Module) -> PoseModel:
    head = GlobalPoolHead(encoder.out_channels[-1])
    regressor = PoseRegressor(head.out_features, config["hidden"], config["dropout"])
    return PoseModel(encoder, None, head, regressor)


_HEAD_BUILDERS: dict[str, Callable[[int, dict[str, Any]], nn.Module]] = {
    "conv": lambda channels, config: ConvHead(channels, config["input_size"]),
    "spp": lambda channels, config: SPPHead(channels, config["spp_levels"]),
}


def _build_hourglass(config: dict[str, Any], encoder: nn.Module) -> PoseModel:
    decoder = HourglassDecoder(config["fusion"], encoder.out_channels)
    head = _HEAD_BUILDERS[config["head"]](decoder.out_channels, config)
    regressor = PoseRegressor(head.out_features, config["hidden"], config["dropout"])
    return PoseModel(encoder, decoder, head, regressor)


_HOURGLASS = {**_COMMON, "fusion": "concat", "head": "conv", "spp_levels": (1, 2, 4)}

register_preset(
    Preset(
        "resnet34-pose",
        "ResNet34 encoder + global average pooling + regressor (PoseNet-style baseline)",
        _COMMON,
        _build_resnet_pose,
    )
)
register_preset(
    Preset(
        "hourglass-pose",
        "Hourglass-Pose: ResNet34 encoder, up-conv decoder with concatenated skips",
        {**_HOURGLASS, "fusion": "concat"},
        _build_hourglass,
        input_multiple=32,
    )
)
register_preset(
    Preset(
        "hourglasssum-pose",
        "HourglassSum-Pose: ResNet34 encoder, up-conv decoder with summed skips",
        {**_HOURGLASS, "fusion": "sum"},
        _build_hourglass,
        input_multiple=32,
    )
)
