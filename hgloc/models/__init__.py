"""Pose regression networks: encoders (ResNet34 the paper's), hourglass decoder, heads, registries.

Build models by preset name; every model carries a JSON-able ``model.config`` from which
:func:`model_from_config` rebuilds the same architecture::

    from hgloc.models import build_model, model_from_config
    model = build_model("hourglasssum-pose", weights=None)   # or weights="imagenet" / a path
    q_B4, t_B3 = model(image_B3HW)                           # eval mode: unit q, w >= 0
    twin = model_from_config(model.config)                    # same state_dict keys/shapes
    build_model("hourglass-pose", encoder="resnet18")         # or resnet50, timm:NAME

See ``docs/models.md`` for the presets, options and parameter counts.
"""

from hgloc.models.decoder import FUSIONS, HourglassDecoder
from hgloc.models.encoder import ResNetEncoder, imagenet_cache_path
from hgloc.models.encoders import (
    ENCODERS,
    build_encoder,
    describe_encoders,
    encoder_names,
    register_encoder,
)
from hgloc.models.heads import HEADS, ConvHead, GlobalPoolHead, PoseRegressor, SPPHead
from hgloc.models.pose import PoseModel
from hgloc.models.registry import (
    PRESETS,
    Preset,
    build_model,
    count_parameters,
    describe_presets,
    list_presets,
    model_from_config,
    register_preset,
)

__all__ = [
    "ENCODERS",
    "FUSIONS",
    "HEADS",
    "PRESETS",
    "ConvHead",
    "GlobalPoolHead",
    "HourglassDecoder",
    "PoseModel",
    "PoseRegressor",
    "Preset",
    "ResNetEncoder",
    "SPPHead",
    "build_encoder",
    "build_model",
    "count_parameters",
    "describe_encoders",
    "describe_presets",
    "encoder_names",
    "imagenet_cache_path",
    "list_presets",
    "model_from_config",
    "register_encoder",
    "register_preset",
]
