"""Ablation: skip fusion none / concat / sum (HourglassSum-Pose otherwise).

The paper compares concatenation (Hourglass-Pose) with element-wise sum (HourglassSum-Pose);
'none' removes the skips. Writes OUT/ablation_fusion.md and OUT/ablation_fusion.png.
"""

from __future__ import annotations

from hgloc.experiments.recipe import run_recipe
from hgloc.experiments.variants import Variant


def variants(config) -> list[Variant]:
    return [
        Variant(f"fusion-{f}", "hourglasssum-pose", {"fusion": f})
        for f in ("none", "concat", "sum")
    ]


if __name__ == "__main__":
    run_recipe(__doc__, "ablation_fusion", "Skip fusion", variants)
