"""Baseline: ResNet34-Pose (encoder + global pooling + regressor) vs HourglassSum-Pose.

Shows what the hourglass decoder and its skips add over the PoseNet-style ResNet34 regressor.
Writes OUT/baseline.md and OUT/baseline.png.
"""

from __future__ import annotations

from hgloc.experiments.recipe import run_recipe
from hgloc.experiments.variants import Variant


def variants(config) -> list[Variant]:
    return [
        Variant("resnet34-pose", "resnet34-pose"),
        Variant("hourglasssum-pose", "hourglasssum-pose"),
    ]


if __name__ == "__main__":
    run_recipe(__doc__, "baseline", "ResNet34-Pose vs HourglassSum-Pose", variants)
