"""Pose regression networks: ResNet34 encoder, hourglass decoder, heads, and the registry.

Build models by preset name; every model carries a JSON-able ``model.config`` from which
:func:`model_from_config` rebuilds the same architecture::

    from hgloc.models import build_model, model_from_config
    model = build_model("hourglasssum-pose", weights=None)   # or weights="imagenet" / a path
    q_B4, t_B3 = model(image_B3HW)                           # eval mode: unit q, w >= 0
    twin = model_from_config(model.config)                    # same state_dict keys/shapes

See ``docs/models.md`` for the presets, options and parameter counts.
"""

from hgloc.models.decoder import FUSIONS, HourglassDecoder
from hgloc.models.encoder import ResNet34Encoder, imagenet_cache_path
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
    "FUSIONS",
    "HEADS",
    "PRESETS",
    "ConvHead",
    "GlobalPoolHead",
    "HourglassDecoder",
    "PoseModel",
    "PoseRegressor",
    "Preset",
    "ResNet34Encoder",
    "SPPHead",
    "build_model",
    "count_parameters",
    "describe_presets",
    "imagenet_cache_path",
    "list_presets",
    "model_from_config",
    "register_preset",
]
