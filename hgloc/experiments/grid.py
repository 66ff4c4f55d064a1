"""The validation grid search for beta, chosen per scene on frames held out of training.

The protocol of ``recipes/beta_grid.py`` and ``recipes/table1.py --beta grid``: each beta
trains with ``--val auto`` (frames held out of the training split), and per scene the beta
with the best validation score at the end of its schedule is chosen. The test split plays
no part in the choice.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path

from hgloc.experiments.launch import launch
from hgloc.experiments.recipe import recipe_run
from hgloc.experiments.variants import Variant

__all__ = [
    "GRID_BETAS",
    "SMOKE_GRID_BETAS",
    "choose",
    "end_of_schedule_validation",
    "grid_variants",
    "train_grid",
]

#: The paper's range for beta ("between 1 to 10"), and the ``--smoke`` grid.
GRID_BETAS = tuple(float(b) for b in range(1, 11))
SMOKE_GRID_BETAS = (1.0, 5.0, 10.0)


def grid_variants(betas: Sequence[float], model: str = "hourglasssum-pose") -> list[Variant]:
    """Return one variant per beta, labelled ``beta-<b>``.

    Args:
        betas: the betas of the grid (:data:`GRID_BETAS`, :data:`SMOKE_GRID_BETAS`).
        model: the model preset every variant trains.
    """
    return [Variant(f"beta-{b:g}", model, train={"beta": float(b)}) for b in betas]


def end_of_schedule_validation(run: Path) -> dict:
    """Return the ``val`` record of the last epoch in ``run/metrics.jsonl``.

    Args:
        run: a finished run folder trained with validation frames.

    Raises:
        SystemExit: the last epoch has no validation record.
    """
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    last = records[-1]
    if "val" not in last:
        raise SystemExit(f"{run}/metrics.jsonl: the last epoch has no validation record")
    return last["val"]


def choose(grid: list[dict]) -> dict:
    """Return the grid entry with the lowest finite validation score (the first on ties).

    Args:
        grid: one entry per beta, each with ``val["score"]`` (:func:`train_grid`'s ``grid``).

    Raises:
        SystemExit: no entry has a finite score.
    """
    finite = [g for g in grid if math.isfinite(g["val"]["score"])]
    if not finite:
        raise SystemExit("no beta reached a finite validation score")
    return min(finite, key=lambda g: g["val"]["score"])


def train_grid(config, data: Path, scenes: Sequence[str], variants: Sequence[Variant]) -> dict:
    """Train the grid's variants on held-out validation and choose per scene.

    Every variant trains with ``--val auto`` in ``OUT/runs/val/<label>/<scene>`` (finished
    runs are kept); returns ``{scene: (grid, best, variant)}``.

    ``grid`` lists ``{"beta", "val", "validation"}`` per variant, ``best`` its chosen entry
    (:func:`choose`), ``variant`` the chosen variant (without the held-out frames). The
    trainings of every scene go to the recipe's launcher at once
    (:func:`hgloc.experiments.launch.launch`); the choices are the same by any launcher.

    Args:
        config: the recipe's :class:`~hgloc.experiments.recipe.RecipeConfig`.
        data: the prepared dataset folder.
        scenes: the scenes to choose a beta for.
        variants: the grid (:func:`grid_variants`), each with its ``beta`` training override.

    Raises:
        RunsPending: ``--launcher slurm``: the grid was submitted (or is not finished yet).
    """
    held = {v.label: dataclasses.replace(v, train={**v.train, "val": "auto"}) for v in variants}
    runs = {
        (scene, v.label): recipe_run(
            config,
            data,
            scene,
            held[v.label],
            config.out / "runs" / "val" / v.label / scene,
            evaluate=False,
        )
        for scene in scenes
        for v in variants
    }
    launch(config, [r for r in runs.values() if not r.done()], config.out, config.recipe)
    chosen = {}
    for scene in scenes:
        grid = []
        for v in variants:
            run = runs[scene, v.label].folder
            saved = json.loads((run / "config.json").read_text())
            grid.append(
                {
                    "beta": v.train["beta"],
                    "val": end_of_schedule_validation(run),
                    "validation": saved["validation"],
                }
            )
        best = choose(grid)
        variant = next(v for v in variants if v.train["beta"] == best["beta"])
        chosen[scene] = (grid, best, variant)
    return chosen
