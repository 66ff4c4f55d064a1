"""Which hgloc model variants the paper reports, so that reports compare like with like.

The paper's Table 1 has two hourglass methods: Hourglass-Pose (skip fusion by
concatenation, the final conv module) and HourglassSum-Pose (element-wise sum, conv
module). Any other variant (no skips, the SPP head, the plain ResNet34 regressor) has no
paper row, whatever preset it was built from. The numbers themselves live in
:data:`hgloc.metrics.PAPER_TABLE1`.
"""

from __future__ import annotations

from collections.abc import Mapping

from hgloc.metrics import paper_result

__all__ = ["PAPER_VARIANTS", "paper_method", "paper_row"]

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
