"""Fixed beta vs learned homoscedastic weighting (Kendall & Cipolla 2017).

Fixed: the per-scene default beta of hgloc.training.train. Learned: s_t, s_q trained with the model
(initial 0 and -3). Writes OUT/learned_weights.md and OUT/learned_weights.png.
"""

from __future__ import annotations

from hgloc.experiments.recipe import run_recipe
from hgloc.experiments.variants import Variant


def variants(config) -> list[Variant]:
    return [Variant("beta-default"), Variant("learned", train={"loss": "learned"})]


if __name__ == "__main__":
    run_recipe(__doc__, "learned_weights", "Fixed beta vs learned weighting", variants)
