"""The paper's beta grid: HourglassSum-Pose trained with beta = 1..10, chosen on validation.

The paper tunes beta between 1 and 10 per scene without saying on which frames. Here the
choice never sees the test split: each beta trains with `--val auto` (frames held out of
the training split), the beta with the best validation score at the end of its schedule
is chosen, and that beta is retrained on the full training split and reported on test.
Writes OUT/beta_grid.md (validation columns per beta, the test column of the chosen one),
OUT/beta_choice.json and OUT/beta_grid.png; --betas picks the grid (with --smoke, three
values by default).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from hgloc.core.options import option
from hgloc.experiments.grid import GRID_BETAS, SMOKE_GRID_BETAS, grid_variants, train_grid
from hgloc.experiments.recipe import RecipeConfig, resolve_data, run_recipe, run_runs
from hgloc.experiments.runs import RunsPending
from hgloc.experiments.variants import Variant
from hgloc.metrics import format_result


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",")]


@dataclass(frozen=True)
class BetaGridConfig(RecipeConfig):
    """Every recipe's options and the grid's ``--betas``."""

    betas: list[float] | None = option(
        None, parse=_floats, help="comma-separated beta values (default: 1,2,...,10)"
    )

    def resolved_betas(self) -> list[float]:
        """Return the grid: ``betas``, else 1..10, or three values with ``--smoke``."""
        if self.betas:
            return list(self.betas)
        return list(SMOKE_GRID_BETAS if self.smoke else GRID_BETAS)


def variants(config: BetaGridConfig) -> list[Variant]:
    return grid_variants(config.resolved_betas())


def run_grid(config: BetaGridConfig, grid_variants: list[Variant]) -> list[dict]:
    """Train the grid with validation, choose per scene, retrain and evaluate the choices.

    Both stages go to the recipe's launcher (``--launcher``, ``--jobs``); with
    ``--launcher slurm`` the retrainings are submitted by the run after the grid finished.
    """
    if config.seeds != 1:
        raise SystemExit("beta_grid: --seeds is not supported (it trains with --seed only)")
    data, scenes = resolve_data(config)
    chosen = {
        scene: (grid, best, variant, config.out / "runs" / "chosen" / variant.label / scene)
        for scene, (grid, best, variant) in train_grid(config, data, scenes, grid_variants).items()
    }
    items = [(variant, scene, run, config.seed) for scene, (_, _, variant, run) in chosen.items()]
    try:
        done = run_runs(config, data, items)
    except RunsPending as err:  # the report needs every scene's choice: no partial table
        raise RunsPending(str(err), failed=err.failed) from None
    summaries, choice = [], {}
    for summary, (scene, (grid, best, variant, _)) in zip(done, chosen.items()):
        choice[scene] = {
            "beta": best["beta"],
            "val_score": best["val"]["score"],
            "validation": best["validation"],
            "grid": grid,
        }
        summaries.append(
            {
                **summary,
                "variant": f"{variant.label} (chosen)",
                "grid": grid,
                "chosen_beta": best["beta"],
                "validation": best["validation"],
            }
        )
    config.out.mkdir(parents=True, exist_ok=True)
    (config.out / "beta_choice.json").write_text(json.dumps(choice, indent=2) + "\n")
    return summaries


def markdown(summaries: list[dict]) -> str:
    """Return the report: validation medians and score per beta, test of the chosen beta."""
    lines = [
        "# Beta grid: chosen on validation, reported on test",
        "",
        "| scene | beta | validation median | validation score | test median (retrained on the full train split) |",
        "| --- | ---: | --- | ---: | --- |",
    ]
    for s in summaries:
        for g in s["grid"]:
            v = g["val"]
            mark = g["beta"] == s["chosen_beta"]
            test = (
                format_result(s["median_translation_m"], s["median_rotation_deg"]) if mark else ""
            )
            lines.append(
                f"| {s['scene']} | {g['beta']:g}{' (chosen)' if mark else ''} | "
                f"{format_result(v['median_translation_m'], v['median_rotation_deg'])} | "
                f"{v['score']:.3f} | {test} |"
            )
    lines += [
        "",
        "Selected: per scene, the beta with the lowest validation score (median "
        "translation and rotation errors each divided by the mean-pose predictor's on the "
        "same frames, summed) at the end of its schedule. Validation frames: "
        + "; ".join(f"{s['scene']}: {s['validation']}" for s in summaries)
        + ". The chosen beta was retrained on every training frame and is reported at the "
        "end of its schedule on the test split, which no choice saw.",
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    run_recipe(
        __doc__,
        "beta_grid",
        "Beta grid (chosen on validation, test of the chosen)",
        variants,
        markdown=markdown,
        run=run_grid,
        config_class=BetaGridConfig,
    )
