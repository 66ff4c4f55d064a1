"""The paper's beta grid: HourglassSum-Pose trained with beta = 1..10.

The paper tunes beta between 1 and 10 per scene. Writes OUT/beta_grid.md and
OUT/beta_grid.png; --betas picks the grid (with --smoke, three values by default).
"""

from __future__ import annotations

from hgloc.experiments import Variant, run_recipe


def variants(args) -> list[Variant]:
    betas = args.betas or ([1.0, 5.0, 10.0] if args.smoke else [float(b) for b in range(1, 11)])
    return [Variant(f"beta-{b:g}", "hourglasssum-pose", train={"beta": b}) for b in betas]


def add_arguments(parser) -> None:
    parser.add_argument("--betas", type=lambda s: [float(v) for v in s.split(",")], default=None,
                        help="comma-separated beta values (default: 1,2,...,10)")  # fmt: skip


if __name__ == "__main__":
    run_recipe(__doc__, "beta_grid", "Beta grid", variants, add_arguments=add_arguments)
