"""Which hgloc model variants the paper reports, so that reports compare like with like.

The paper's Table 1 has two hourglass methods: Hourglass-Pose (skip fusion by
concatenation, the final conv module) and HourglassSum-Pose (element-wise sum, conv
module). Any other variant (no skips, the SPP head, the plain ResNet34 regressor) has no
paper row, whatever preset it was built from. This module is the one home of
the paper's facts: Table 1 (:data:`PAPER_TABLE1`, its average row), the variant mapping,
and hgloc's per-scene default beta derived from them. It imports nothing from hgloc.
"""

from __future__ import annotations

from collections.abc import Mapping

__all__ = [
    "ADAM_BETAS",
    "BATCH_SIZE",
    "CROP_SIZE",
    "DEFAULT_BETA",
    "DROPOUT",
    "EPOCHS",
    "HIDDEN",
    "IMAGE_SIZE",
    "LR",
    "LR_GAMMA",
    "LR_STAGES",
    "WEIGHT_DECAY",
    "PAPER_TABLE1",
    "PAPER_TABLE1_AVERAGE",
    "PAPER_VARIANTS",
    "PRESET_TO_METHOD",
    "SEVEN_SCENES",
    "default_beta",
    "lr_milestones",
    "paper_method",
    "paper_result",
    "paper_row",
]

#: The paper's training setup (Section 4): images rescaled to smaller side 256, random
#: 224x224 crops, Adam with betas (0.9, 0.99) and weight decay 1e-5, batch 40, lr 1e-3 for
#: 50 epochs, then 1e-4 for 40 and 1e-5 for 30 (120 in all), dropout 0.5 after the
#: 2048-wide localization layer. Every default that means "the paper's" reads these.
IMAGE_SIZE = 256
CROP_SIZE = 224
LR_STAGES = (50, 40, 30)
EPOCHS = sum(LR_STAGES)
BATCH_SIZE = 40
LR = 1e-3
LR_GAMMA = 0.1
ADAM_BETAS = (0.9, 0.99)
WEIGHT_DECAY = 1e-5
DROPOUT = 0.5
HIDDEN = 2048


def lr_milestones(epochs: int = EPOCHS) -> tuple[int, int]:
    """Return the epochs at which the lr drops: the paper's 50 and 90 of 120, scaled to ``epochs``.

    At least 1 each (MultiStepLR applies a milestone of 0 before the first epoch).
    """
    first, second = LR_STAGES[0], LR_STAGES[0] + LR_STAGES[1]
    return (max(1, round(epochs * first / EPOCHS)), max(1, round(epochs * second / EPOCHS)))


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


#: The seven scenes in the order of the paper's Table 1.
SEVEN_SCENES = ("chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs")


def _table(rows: list[tuple]) -> dict[str, tuple[float, float | None]]:
    return dict(zip(SEVEN_SCENES, rows))


#: Melekhov et al. (ICCVW 2017), Table 1: median (translation m, rotation deg) per scene.
#: VidLoc reports no orientation error (None).
PAPER_TABLE1: dict[str, dict[str, tuple[float, float | None]]] = {
    "PoseNet": _table(
        [
            (0.32, 8.12),
            (0.47, 14.4),
            (0.29, 12.0),
            (0.48, 7.68),
            (0.47, 8.42),
            (0.59, 8.64),
            (0.47, 13.8),
        ]
    ),
    "Bayesian PoseNet": _table(
        [
            (0.37, 7.24),
            (0.43, 13.7),
            (0.31, 12.0),
            (0.48, 8.04),
            (0.61, 7.08),
            (0.58, 7.54),
            (0.48, 13.1),
        ]
    ),
    "LSTM-Pose": _table(
        [
            (0.24, 5.77),
            (0.34, 11.9),
            (0.21, 13.7),
            (0.30, 8.08),
            (0.33, 7.00),
            (0.37, 8.83),
            (0.40, 13.7),
        ]
    ),
    "VidLoc": _table(
        [
            (0.18, None),
            (0.26, None),
            (0.14, None),
            (0.26, None),
            (0.36, None),
            (0.31, None),
            (0.26, None),
        ]
    ),
    "Hourglass-Pose": _table(
        [
            (0.15, 6.53),
            (0.29, 11.59),
            (0.21, 14.52),
            (0.21, 9.25),
            (0.27, 6.93),
            (0.27, 9.82),
            (0.29, 13.07),
        ]
    ),
    "HourglassSum-Pose": _table(
        [
            (0.15, 6.17),
            (0.27, 10.84),
            (0.19, 11.63),
            (0.21, 8.48),
            (0.25, 7.01),
            (0.27, 10.15),
            (0.29, 12.46),
        ]
    ),
}

#: The paper's "Average" row, as printed (not recomputed).
PAPER_TABLE1_AVERAGE: dict[str, tuple[float, float | None]] = {
    "PoseNet": (0.44, 10.4),
    "Bayesian PoseNet": (0.47, 9.81),
    "LSTM-Pose": (0.31, 9.85),
    "VidLoc": (0.25, None),
    "Hourglass-Pose": (0.24, 10.24),
    "HourglassSum-Pose": (0.23, 9.53),
}

#: hgloc model presets that correspond to a method of the paper's Table 1.
PRESET_TO_METHOD = {"hourglass-pose": "Hourglass-Pose", "hourglasssum-pose": "HourglassSum-Pose"}


def paper_result(scene: str, method: str) -> tuple[float, float | None] | None:
    """Return the paper's (median m, median deg) for ``scene`` and ``method``, or None.

    ``method`` is a Table 1 column name ("HourglassSum-Pose") or an hgloc preset name
    ("hourglasssum-pose"); ``scene`` a 7-Scenes folder name ("redkitchen") or "average".
    """
    method = PRESET_TO_METHOD.get(method, method)
    if scene == "average":
        return PAPER_TABLE1_AVERAGE.get(method)
    return PAPER_TABLE1.get(method, {}).get(scene)


#: ``(fusion, head)`` of the hourglass models -> the paper's Table 1 method name.
PAPER_VARIANTS = {("concat", "conv"): "Hourglass-Pose", ("sum", "conv"): "HourglassSum-Pose"}


def paper_method(model_config: Mapping) -> str | None:
    """Return the Table 1 method a model config reproduces, or None if the paper has no such row.

    ``model_config`` is a model's ``config`` (as stored in checkpoints): its skip fusion and
    head decide, not its preset name, so ``hourglasssum-pose`` with ``fusion=none`` or
    ``head=spp`` maps to None.
    """
    if "fusion" not in model_config or "head" not in model_config:
        return None
    return PAPER_VARIANTS.get((model_config["fusion"], model_config["head"]))


def paper_row(scene: str, model_config: Mapping) -> dict | None:
    """Return ``{"method", "median_translation_m", "median_rotation_deg"}`` or None.

    None when the variant is not one the paper reports, or the scene is not in Table 1.
    """
    method = paper_method(model_config)
    result = paper_result(scene, method) if method else None
    if result is None:
        return None
    return {"method": method, "median_translation_m": result[0], "median_rotation_deg": result[1]}
