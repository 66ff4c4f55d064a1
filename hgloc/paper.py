"""Which hgloc model variants the paper reports, so that reports compare like with like.

The paper's Table 1 has two hourglass methods: Hourglass-Pose (skip fusion by
concatenation, the final conv module) and HourglassSum-Pose (element-wise sum, conv
module). Any other variant (no skips, the SPP head, the plain ResNet34 regressor) has no
paper row, whatever preset it was built from; nor does a variant that differs from the
paper's model in any other defining setting (:data:`PAPER_SETTINGS`: the ImageNet ResNet34
encoder, the beta loss, hidden 2048, dropout 0.5, 224 crops, the original 7-Scenes poses).
This module is the one home of the paper's facts: Table 1 (:data:`PAPER_TABLE1`, its average
row), the variant mapping, and the per-scene beta derived from the paper's test results
(:data:`PAPER_TEST_BETA`, used only when asked for: ``--beta paper``). It imports nothing
from hgloc.
"""

from __future__ import annotations

from collections.abc import Mapping

__all__ = [
    "ADAM_BETAS",
    "BATCH_SIZE",
    "CROP_SIZE",
    "DROPOUT",
    "EPOCHS",
    "HIDDEN",
    "IMAGE_SIZE",
    "LR",
    "LR_GAMMA",
    "LR_STAGES",
    "WEIGHT_DECAY",
    "PAPER_BETA_NOTE",
    "PAPER_BETA_SOURCE",
    "PAPER_SETTINGS",
    "PAPER_TABLE1",
    "PAPER_TABLE1_AVERAGE",
    "PAPER_TEST_BETA",
    "PAPER_VARIANTS",
    "PRESET_TO_METHOD",
    "SEVEN_SCENES",
    "lr_milestones",
    "paper_method",
    "paper_mismatch",
    "paper_note",
    "paper_result",
    "paper_row",
    "paper_test_beta",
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

    Args:
        epochs: the run's number of epochs (the paper's :data:`EPOCHS`, 120, by default).
    """
    first, second = LR_STAGES[0], LR_STAGES[0] + LR_STAGES[1]
    return (max(1, round(epochs * first / EPOCHS)), max(1, round(epochs * second / EPOCHS)))


#: Per-scene beta derived from the paper's TEST results: they balance the two loss terms at
#: the paper's own HourglassSum-Pose test medians (beta ~ t_med / ||q - q'|| with
#: ||q - q'|| ~ rot_med / 2 in radians), rounded. A hyperparameter taken from the numbers a
#: reproduction is compared with, so never a default: only ``--beta paper`` uses them, and
#: every run, summary and table that does says so (:data:`PAPER_BETA_NOTE`). The default
#: beta comes from the training poses (``hgloc.data.prepare.stats.default_beta_from_poses``).
PAPER_TEST_BETA = {
    "chess": 3.0,
    "fire": 3.0,
    "heads": 2.0,
    "office": 3.0,
    "pumpkin": 4.0,
    "redkitchen": 3.0,
    "stairs": 3.0,
}
#: ``beta_source`` of a run trained with :data:`PAPER_TEST_BETA`, and its label in reports.
PAPER_BETA_SOURCE = "paper test results"
PAPER_BETA_NOTE = "beta derived from the paper's test results"


def paper_test_beta(scene: str) -> float | None:
    """Return :data:`PAPER_TEST_BETA`'s value for ``scene``, None for a scene outside 7-Scenes.

    Args:
        scene: a 7-Scenes folder name (``"redkitchen"``).
    """
    return PAPER_TEST_BETA.get(scene)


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

    Args:
        scene: a 7-Scenes folder name, or ``"average"`` for the printed average row.
        method: a Table 1 method name or an hgloc preset name (:data:`PRESET_TO_METHOD`).

    Returns:
        ``(translation m, rotation deg)`` medians, the rotation None for VidLoc; None for an
        unknown method or scene.
    """
    method = PRESET_TO_METHOD.get(method, method)
    if scene == "average":
        return PAPER_TABLE1_AVERAGE.get(method)
    return PAPER_TABLE1.get(method, {}).get(scene)


#: ``(fusion, head)`` of the hourglass models -> the paper's Table 1 method name.
PAPER_VARIANTS = {("concat", "conv"): "Hourglass-Pose", ("sum", "conv"): "HourglassSum-Pose"}


#: Every setting that defines the paper's model besides fusion and head, in the order they
#: are checked: ``(label, where, key, the paper's value)``; ``where`` is ``"model"`` (the
#: model config), ``"train"`` (a run's training config) or ``"data"`` (the poses trained on:
#: the training config's or the manifest's ``pose_source``, "original" when absent).
PAPER_SETTINGS = (
    ("encoder", "model", "encoder", "resnet34"),
    ("encoder weights", "model", "weights", "imagenet"),
    ("loss", "train", "loss", "beta"),
    ("hidden", "model", "hidden", HIDDEN),
    ("dropout", "model", "dropout", DROPOUT),
    ("fusion", "model", "fusion", ("concat", "sum")),
    ("head", "model", "head", "conv"),
    ("crop", "model", "input_size", (CROP_SIZE, CROP_SIZE)),
    ("poses", "data", "pose_source", "original"),
)
#: The file name of torchvision's ImageNet ResNet34 weights (``--encoder-weights FILE`` offline).
_IMAGENET_FILE = "resnet34-b627a593.pth"
#: A model config without the key has this value: configs from before the encoder registry
#: were all ResNet34's.
_ABSENT = {"encoder": "resnet34"}


def _matches(key: str, value, paper) -> bool:
    if key == "weights" and isinstance(value, str):
        name = value.replace("\\", "/").rsplit("/", 1)[-1]
        return value.lower() == "imagenet" or name == _IMAGENET_FILE
    if key == "input_size":
        return value is not None and tuple(value) == paper
    return value in paper if isinstance(paper, tuple) else value == paper


def _show(value) -> str:
    if isinstance(value, (list, tuple)):
        return "x".join(str(v) for v in value)
    return "none" if value is None else str(value)


def paper_mismatch(
    model_config: Mapping, train_config: Mapping | None = None, manifest: Mapping | None = None
) -> str | None:
    """Return the first setting in which a run differs from the paper's model, or None.

    ``"loss learned"``, ``"hidden 64"``, ``"poses <source>"``... (:data:`PAPER_SETTINGS`, in
    order).

    Args:
        model_config: the run's model config (a checkpoint's ``model_config``).
        train_config: the run's training config (a checkpoint's ``train_config``); without
            one the loss is ``"not recorded"``.
        manifest: the prepared scene's manifest, whose ``pose_source`` names the poses
            trained on (``"original"`` when absent); None for none.
    """
    data = {**(manifest or {}), **(train_config or {})}
    for label, where, key, paper in PAPER_SETTINGS:
        if where == "data":
            sources = [(m or {}).get("pose_source", "original") for m in (manifest, train_config)]
            value = next((v for v in sources if v != "original"), "original")
        else:
            given = model_config if where == "model" else data
            if where == "train" and key not in given:
                return f"{label} not recorded"
            value = given.get(key, _ABSENT.get(key))  # no decoder: fusion None, "none"
        if not _matches(key, value, paper):
            return f"{label} {_show(value)}"
    return None


def paper_method(
    model_config: Mapping, train_config: Mapping | None = None, manifest: Mapping | None = None
) -> str | None:
    """Return the Table 1 method a run reproduces, or None if the paper has no such row.

    Fusion and head pick the method (:data:`PAPER_VARIANTS`), not the preset name; every other
    setting of :data:`PAPER_SETTINGS` must be the paper's too (:func:`paper_mismatch`), so
    ``hourglasssum-pose`` with ``fusion=none``, ``head=spp``, the learned loss, a random
    encoder or ``hidden=64`` maps to None. Without ``train_config`` only the model is checked.

    Args:
        model_config: the run's model config (a checkpoint's ``model_config``), with at
            least ``fusion`` and ``head``.
        train_config: the run's training config (a checkpoint's ``train_config``); None
            checks only the model (and the poses).
        manifest: the prepared scene's manifest (its ``pose_source``), or None.
    """
    if train_config is None:
        train_config = {"loss": "beta"}
    if paper_mismatch(model_config, train_config, manifest) is not None:
        return None
    return PAPER_VARIANTS.get((model_config["fusion"], model_config["head"]))


def paper_row(
    scene: str,
    model_config: Mapping,
    train_config: Mapping | None = None,
    manifest: Mapping | None = None,
) -> dict | None:
    """Return ``{"method", "median_translation_m", "median_rotation_deg"}`` or None.

    None when the run is not the paper's variant (:func:`paper_method`), or the scene is not
    in Table 1.

    Args:
        scene: a 7-Scenes folder name, or ``"average"``.
        model_config: the run's model config (a checkpoint's ``model_config``), with at
            least ``fusion`` and ``head``.
        train_config: the run's training config (a checkpoint's ``train_config``); None
            checks only the model (and the poses).
        manifest: the prepared scene's manifest (its ``pose_source``), or None.
    """
    method = paper_method(model_config, train_config, manifest)
    result = paper_result(scene, method) if method else None
    if result is None:
        return None
    return {"method": method, "median_translation_m": result[0], "median_rotation_deg": result[1]}


def paper_note(
    scene: str,
    model_config: Mapping,
    train_config: Mapping | None = None,
    manifest: Mapping | None = None,
) -> str | None:
    """Return why a Table 1 scene has no paper numbers for this run, or None.

    ``"paper: not this variant (loss learned)"``: the first differing setting. None when the
    run has its paper row, or the scene is not in Table 1 (nothing to compare with).

    Args:
        scene: a 7-Scenes folder name.
        model_config: the run's model config (a checkpoint's ``model_config``), with at
            least ``fusion`` and ``head``.
        train_config: the run's training config (a checkpoint's ``train_config``); None
            checks only the model (and the poses).
        manifest: the prepared scene's manifest (its ``pose_source``), or None.
    """
    if scene not in PAPER_TABLE1["HourglassSum-Pose"]:
        return None
    if paper_row(scene, model_config, train_config, manifest) is not None:
        return None
    if train_config is None:
        train_config = {"loss": "beta"}
    why = paper_mismatch(model_config, train_config, manifest)
    if why is None:  # every setting matches but fusion/head are no Table 1 pair
        why = f"fusion {_show(model_config.get('fusion'))}, head {_show(model_config.get('head'))}"
    return f"paper: not this variant ({why})"
