"""Reproduce the paper's Table 1: Hourglass-Pose and HourglassSum-Pose on every scene.

Writes OUT/table1.md (the paper's columns beside the measured ones, their ratio, and the
average row) and OUT/table1.png. Every run trains on the whole training split and is reported
at the end of its schedule (final.pt) on the test split: nothing is selected on test. The
precision defaults to tf32 (fp32 storage, TF32 tensor-core math on CUDA; fp32 on CPU).
Finished (variant, scene) runs are skipped, so rerunning resumes. Beta: from each scene's
training poses by default; --beta paper: the per-scene values derived from the paper's test
results (labelled so); --beta grid: the validation grid search of recipes/beta_grid.py per
scene first (OUT/beta_choice.json), then both models with the chosen beta. --seeds N: N seeds
per run, cells mean ± std.
Example (GPU): python recipes/table1.py --data cache/7scenes --out cache/runs/table1
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

from hgloc.core.options import option
from hgloc.experiments.grid import GRID_BETAS, SMOKE_GRID_BETAS, grid_variants, train_grid
from hgloc.experiments.recipe import (
    RecipeConfig,
    finish_runs,
    protocol_note,
    recipe_run,
    resolve_data,
    run_recipe,
    run_variants,
)
from hgloc.experiments.variants import Variant, seed_runs
from hgloc.metrics import format_result
from hgloc.paper import paper_result
from hgloc.reporting.seeds import DIFF_MARK, beta_footnote, differs, seeds_line, spread_result
from hgloc.training.config import parse_beta

VARIANTS = [
    Variant("hourglass-pose", "hourglass-pose"),
    Variant("hourglasssum-pose", "hourglasssum-pose"),
]


@dataclass(frozen=True)
class Table1Config(RecipeConfig):
    """Every recipe's options; ``--beta`` also takes ``grid``."""

    beta: float | str | None = option(
        None,
        parse=lambda text: parse_beta(text, ("paper", "grid")),
        help="a number; 'paper' (the per-scene values derived from the paper's test results, "
        "labelled so); 'grid' (chosen per scene on validation frames, recipes/beta_grid.py's "
        "protocol); default: from each scene's training poses",
    )


def run_table1(config: Table1Config, variants: list[Variant]) -> list[dict]:
    """Run the variants; with ``--beta grid`` choose each scene's beta on validation first."""
    if config.beta != "grid":
        return run_variants(config, variants)
    data, scenes = resolve_data(config)
    betas = grid_variants(SMOKE_GRID_BETAS if config.smoke else GRID_BETAS)
    chosen = train_grid(config, data, scenes, betas)
    runs, choice = [], {}
    for scene, (grid, best, _) in chosen.items():
        one = dataclasses.replace(config, scenes=scene, beta=best["beta"])
        runs += [
            (recipe_run(one, data, sc, v, folder), v, seed)
            for v, sc, folder, seed in seed_runs(one, variants, [scene])
        ]
        choice[scene] = {
            "beta": best["beta"],
            "val_score": best["val"]["score"],
            "validation": best["validation"],
            "grid": grid,
        }
    summaries = finish_runs(config, runs)  # one launch (one Slurm array) for every scene
    config.out.mkdir(parents=True, exist_ok=True)
    (config.out / "beta_choice.json").write_text(json.dumps(choice, indent=2) + "\n")
    return summaries


def _groups(summaries: list[dict]) -> dict[tuple[str, str], list[dict]]:
    by: dict[tuple[str, str], list[dict]] = {}
    for s in summaries:
        by.setdefault((s["scene"], s["variant"]), []).append(s)
    return by


def _cell(runs: list[list[float]], seeds: int, marks=("", "")) -> str:
    """``runs``: per seed ``[t, r]``; one seed: the Table 1 cell, several: mean ± std."""
    if seeds == 1:
        return format_result(*runs[0])
    return spread_result([r[0] for r in runs], [r[1] for r in runs], marks=marks)


def _marks(runs, ref) -> tuple[str, str]:
    return tuple(
        DIFF_MARK if differs([r[k] for r in runs], [r[k] for r in ref]) else "" for k in (0, 1)
    )


def _paper(runs: list[dict]) -> tuple[tuple | None, str | None]:
    """The paper's (t, r) when every run is the paper's variant (its summaries' ``paper``),
    else None and why (``"paper: not this variant (...)"``, or None: no such row)."""
    if runs and all(r.get("paper") for r in runs):
        p = runs[0]["paper"]
        return (p["median_translation_m"], p["median_rotation_deg"]), None
    return None, next((r["paper_note"] for r in runs if r.get("paper_note")), None)


def table1(summaries: list[dict]) -> str:
    """Return the markdown of Table 1: paper vs measured medians per scene, plus averages.

    With several seeds per run each measured cell is mean ± std over the seeds (the average
    row: of each seed's average over the scenes), and a HourglassSum-Pose cell is marked
    when it differs from Hourglass-Pose's by more than both spreads.
    """
    scenes = list(dict.fromkeys(s["scene"] for s in summaries))
    by = _groups(summaries)
    seeds = max((len(g) for g in by.values()), default=1)
    head = "| scene |" + "".join(
        f" {v.label} (paper) | {v.label} (measured) | ratio |" for v in VARIANTS
    )
    lines = [head, "| --- |" + " --- | --- | --- |" * len(VARIANTS)]
    per_seed = {v.label: {} for v in VARIANTS}  # label -> seed index -> [[t, r] per scene]
    papered = {v.label: 0 for v in VARIANTS}  # scenes with the paper's row for the variant
    for scene in scenes + ["average"]:
        row, ref = f"| {scene} |", None
        for v in VARIANTS:
            why = None
            if scene == "average":
                every = len(scenes) == 7 and papered[v.label] == 7
                paper = paper_result("average", v.model) if every else None
                got = [[sum(c) / len(c) for c in zip(*rows)] for rows in per_seed[v.label].values()]
            else:
                paper, why = _paper(by.get((scene, v.label), []))
                papered[v.label] += paper is not None
                got = [
                    [s["median_translation_m"], s["median_rotation_deg"]]
                    for s in by.get((scene, v.label), [])
                ]
                for k, r in enumerate(got):
                    per_seed[v.label].setdefault(k, []).append(r)
            mean = [sum(c) / len(c) for c in zip(*got)] if got else None
            ratio = (
                f"{mean[0] / paper[0]:.2f}x, {mean[1] / paper[1]:.2f}x" if paper and got else "—"
            )
            cell = _cell(got, seeds, _marks(got, ref) if ref else ("", "")) if got else "—"
            row += f" {format_result(*paper) if paper else why or '—'} | {cell} | {ratio} |"
            ref = ref or got
        lines.append(row)
    notes = [n for n in (seeds_line(summaries), beta_footnote(summaries)) if n]
    if seeds > 1:
        notes[0] = notes[0].replace("the scene's first variant", "hourglass-pose")
    note = (
        ""
        if len(scenes) == 7
        else "\nThe paper's average row needs all seven scenes; the average here is over the scenes run.\n"
    )
    protocol = "\n" + protocol_note(summaries) + "\n"
    extra = "".join(f"\n{n}\n" for n in notes)
    return (
        "# Table 1: median translation and rotation errors\n\n"
        + "\n".join(lines)
        + "\n"
        + note
        + extra
        + protocol
    )


if __name__ == "__main__":
    run_recipe(
        __doc__,
        "table1",
        "Table 1: Hourglass-Pose vs HourglassSum-Pose",
        lambda config: VARIANTS,
        markdown=table1,
        precision="tf32",
        run=run_table1,
        config_class=Table1Config,
    )
