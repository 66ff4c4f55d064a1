"""Ablation: the final conv module vs spatial pyramid pooling (SPP).

The paper tried SPP instead of the 3x3 conv module and kept the conv (SPP did not help).
Writes OUT/ablation_head.md and OUT/ablation_head.png.
"""

from __future__ import annotations

from hgloc.experiments.recipe import run_recipe
from hgloc.experiments.variants import Variant


def variants(config) -> list[Variant]:
    return [Variant(f"head-{h}", "hourglasssum-pose", {"head": h}) for h in ("conv", "spp")]


if __name__ == "__main__":
    run_recipe(__doc__, "ablation_head", "Conv head vs SPP head", variants)
