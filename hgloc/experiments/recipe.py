"""Running model variants over scenes and reporting them: the machinery behind ``recipes/``.

A recipe names its variants (model preset + options + training overrides) and calls
:func:`run_variants`; each (variant, scene) run lands in ``OUT/runs/<variant>/<scene>/``
with its evaluation in ``eval/``, and is skipped when its ``eval/summary.json`` exists, so
an interrupted recipe resumes where it stopped. ``--smoke`` swaps the data for a tiny
synthetic scene and the paper's sizes for tiny ones, to check a recipe end to end.

The protocol (docs/reproducing.md): every run trains on the whole training split and is
reported at the end of its schedule (``final.pt``) on the test split; nothing is chosen on
the test split. What a recipe must choose (``beta_grid``'s beta) it chooses on validation
frames held out of the training split, then retrains the choice on the full split.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.data.prepare.schema import list_prepared_scenes
from hgloc.devices import DEVICES
from hgloc.errors import HglocError, Preempted
from hgloc.evaluation.evaluate import EvalConfig, evaluate
from hgloc.experiments.jobs import train_jobs
from hgloc.experiments.variants import (
    SMOKE_EPOCHS,
    SMOKE_TRAIN,
    Variant,
    seed_runs,
    train_config,
)
from hgloc.options import add_options, check_positive, from_args, option, parse_size
from hgloc.paper import BATCH_SIZE, CROP_SIZE, EPOCHS, PAPER_BETA_NOTE, PAPER_BETA_SOURCE
from hgloc.progress import progress_option
from hgloc.reporting.plots import bar_plot
from hgloc.reporting.seeds import seed_groups, spread
from hgloc.reporting.tables import variants_table
from hgloc.synth import synth_scene
from hgloc.synth.writer import LAYOUTS
from hgloc.training.config import parse_beta
from hgloc.training.precision import PRECISIONS
from hgloc.training.train import train

__all__ = [
    "RecipeConfig",
    "evaluate_run",
    "recipe_parser",
    "protocol_note",
    "resolve_data",
    "run_recipe",
    "run_variants",
    "train_variant",
    "write_report",
]


@dataclass(frozen=True)
class RecipeConfig:
    """The options every recipe shares (its ``--help``); a recipe with flags of its own
    subclasses it (``recipes/beta_grid.py``'s ``--betas``) and passes the subclass to
    :func:`run_recipe`. ``None`` settings mean the paper's value, or ``--smoke``'s: the
    ``resolved_*`` methods say which."""

    out: Path = option(help="output folder (runs, table, plot)")
    data: Path = option(Path("cache/7scenes"), help="folder written by 'hgloc prepare'")
    scenes: str | None = option(None, help="comma-separated scenes (default: every prepared scene)")
    epochs: int | None = option(
        None, help=f"epochs per run (default: the paper's {EPOCHS}; {SMOKE_EPOCHS} with --smoke)"
    )
    device: str = option("auto", choices=DEVICES, help="device")
    workers: int = option(4, help="DataLoader workers")
    encoder_weights: str = option("imagenet", help="imagenet, none, or a state-dict file")
    seed: int = option(0, help="random seed")
    crop_size: tuple[int, int] | None = option(
        None,
        parse=parse_size,
        help=f"crop N or HxW (default: {CROP_SIZE}; {SMOKE_TRAIN['crop_size'][0]} with --smoke)",
    )
    batch_size: int | None = option(
        None, help=f"batch size (default: {BATCH_SIZE}; {SMOKE_TRAIN['batch_size']} with --smoke)"
    )
    image_size: int = option(32, help="with --smoke: smaller side of the prepared synthetic images")
    precision: str = option(
        "auto",
        choices=PRECISIONS,
        help="training precision (see 'hgloc train --help' and docs/training.md)",
    )
    smoke: bool = option(False, help="tiny synthetic end-to-end check (well under a minute)")
    smoke_layout: str = option(
        "7scenes",
        choices=LAYOUTS,
        help="with --smoke: the dataset layout the synthetic scene is written in and read from",
    )
    progress: str = progress_option(no_progress=True)
    jobs: int = option(
        1,
        help="trainings at once, each a separate 'hgloc train' process with its output in "
        "RUN/train.log: one per GPU round-robin, several sharing a GPU when N exceeds them "
        "(1 = one after the other in this process)",
    )
    gpus: str | None = option(
        None,
        help="with --jobs: comma-separated CUDA device ids, one per training as its "
        "CUDA_VISIBLE_DEVICES (default: every visible GPU)",
    )
    compile: bool = option(False, help="torch.compile each model (see 'hgloc train --help')")
    beta: float | str | None = option(
        None,
        parse=parse_beta,
        help="beta of the variants without their own: a number, or 'paper' (the per-scene "
        "values derived from the paper's test results, labelled so in every table); default: "
        "from each scene's training poses (docs/training.md)",
    )
    seeds: int = option(
        1,
        help="runs per variant and scene, seeds --seed .. --seed+N-1 (with N > 1 in "
        "OUT/runs/<variant>/<scene>/seed-K); tables then show mean ± std over the N seeds",
    )

    def __post_init__(self):
        fix = object.__setattr__
        fix(self, "out", Path(self.out))
        fix(self, "data", Path(self.data))
        check_positive("seeds", self.seeds)
        if isinstance(self.jobs, bool) or not isinstance(self.jobs, int) or self.jobs < 1:
            raise ValueError(f"--jobs must be at least 1 (trainings at once), got {self.jobs!r}")
        if self.gpus is not None:
            ids = str(self.gpus).split(",")
            bad = [
                g
                for g in ids
                if not (g.strip().isdigit() or g.strip().startswith(("GPU-", "MIG-")))
            ]
            if bad:
                raise ValueError(
                    f"--gpus {self.gpus!r}: expected comma-separated CUDA device ids (0,1 or "
                    f"GPU-/MIG- UUIDs), not {bad[0].strip()!r}"
                )

    def resolved_epochs(self) -> int:
        """Return the epochs per run: ``epochs``, else the paper's, or ``--smoke``'s."""
        return self.epochs or (SMOKE_EPOCHS if self.smoke else EPOCHS)

    def resolved_crop_size(self) -> tuple[int, int]:
        """Return the crop: ``crop_size``, else the paper's, or ``--smoke``'s."""
        if self.crop_size is not None:
            return tuple(self.crop_size)
        return tuple(SMOKE_TRAIN["crop_size"]) if self.smoke else (CROP_SIZE, CROP_SIZE)

    def resolved_batch_size(self) -> int:
        """Return the batch size: ``batch_size``, else the paper's, or ``--smoke``'s."""
        if self.batch_size is not None:
            return self.batch_size
        return SMOKE_TRAIN["batch_size"] if self.smoke else BATCH_SIZE

    def resolved_encoder_weights(self) -> str | None:
        """Return the encoder weights as TrainConfig takes them (``none`` is None)."""
        return None if str(self.encoder_weights).lower() == "none" else self.encoder_weights

    def scene_list(self) -> list[str]:
        """Return the scenes given by ``scenes`` (empty: every prepared scene)."""
        return [s for s in (self.scenes or "").split(",") if s]

    def eval_device(self) -> str:
        """Return the device of the evaluations: ``cpu`` when training on CPU, else ``auto``."""
        return "cpu" if self.device == "cpu" else "auto"


def recipe_parser(
    description: str, precision: str = "auto", config_class: type[RecipeConfig] = RecipeConfig
) -> argparse.ArgumentParser:
    """Return the argument parser of a recipe: the options of ``config_class`` (every recipe's
    :class:`RecipeConfig` and the recipe's own), ``precision`` its ``--precision`` default."""
    p = argparse.ArgumentParser(
        description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    return add_options(p, config_class, defaults={"precision": precision})


def resolve_data(config: RecipeConfig) -> tuple[Path, list[str]]:
    """Return ``(data_dir, scenes)``; with ``--smoke``, render and prepare a tiny scene first."""
    if config.smoke:
        return _smoke_data(config), ["smokeroom"]
    scenes = config.scene_list() or list_prepared_scenes(config.data)
    if not scenes:
        raise SystemExit(f"no prepared scene in {config.data}: run 'hgloc prepare' first")
    return config.data, scenes


def _smoke_data(config: RecipeConfig) -> Path:
    """Render the ``--smoke`` scene in ``--smoke-layout`` and prepare it; return the data folder."""
    layout = config.smoke_layout
    suffix = "" if layout == "7scenes" else f"-{layout}"
    raw, data = config.out / f"smoke-raw{suffix}", config.out / f"smoke-data{suffix}"
    markers = {"7scenes": "TestSplit.txt", "cambridge": "dataset_test.txt"}
    marker = markers.get(layout, "test_images.txt")
    if not (raw / "smokeroom" / marker).exists():
        synth_scene(raw, scene="smokeroom", train_seqs=(1,), test_seqs=(2,), frames=10,
                    seed=config.seed, image_size=(48, 64), progress="off", layout=layout,
                    overwrite=True)  # fmt: skip
    listed = layout in ("colmap", "poses")
    split = {"test_list": raw / "smokeroom" / "test_images.txt"} if listed else {}
    root = raw / "smokeroom" if split else raw
    prepare(PrepareConfig(root=root, out=data, scenes=["smokeroom"], format=layout, workers=0,
                          image_size=config.image_size, progress="off", **split))  # fmt: skip
    return data


def evaluate_run(config: RecipeConfig, data: Path, scene: str, run: Path) -> dict:
    """Evaluate ``run``'s ``final.pt`` on ``scene``'s test split into ``run/eval``; return the summary."""
    return evaluate(EvalConfig(checkpoint=run / "final.pt", data=data, scene=scene,
                               out=run / "eval", device=config.eval_device(), progress="off"))  # fmt: skip


def train_variant(config: RecipeConfig, data: Path, scene: str, variant: Variant, run: Path):
    """Train ``variant`` on ``scene`` into ``run`` unless its ``final.pt`` exists; return ``run``.

    Raises:
        Preempted: a signal stopped the training after it wrote ``last.pt``; rerunning the
            recipe resumes it.
    """

    if (run / "final.pt").exists():
        return run
    print(f"train {variant.label}/{scene} -> {run}", flush=True)
    try:
        return train(train_config(config, data, scene, variant, run))
    except Preempted as err:
        raise Preempted(f"{err}\n(or rerun this recipe: it resumes every unfinished run)") from None


def protocol_note(summaries: Sequence[dict]) -> str:
    """Return the sentence a report needs: what was selected, and on which frames."""
    epochs = sorted({str(s.get("checkpoint_epoch")) for s in summaries})
    chosen = sorted({str(s.get("selected_on")) for s in summaries})
    return (
        f"Reported: each run's checkpoint at epoch {', '.join(epochs)} (selected on: "
        f"{'; '.join(chosen)}), evaluated on the whole test split of each scene. "
        "No choice was made on the test split."
    )


def run_variants(config: RecipeConfig, variants: Sequence[Variant]) -> list[dict]:
    """Train and evaluate every variant on every scene (skipping finished runs); return summaries.

    Each summary gains ``variant`` (the label), ``seed``, and the run's ``beta`` and
    ``beta_source`` (from its ``config.json`` for runs evaluated before summaries had them).
    Runs live in ``OUT/runs/<label>/<scene>`` (``.../seed-K`` with ``--seeds N``, N > 1).
    With ``--jobs N`` (N > 1) up to N trainings run at once as child processes
    (:func:`hgloc.experiments.jobs.train_jobs`), each evaluated here as soon as it finishes.

    Raises:
        HglocError: a finished run was trained with another beta rule than asked now.
    """

    data, scenes = resolve_data(config)
    runs = seed_runs(config, variants, scenes)

    fresh = {}  # run -> summary of the runs evaluated just now

    def evaluate_fresh(scene, variant, run) -> dict:
        fresh[run] = evaluate_run(config, data, scene, run)
        return fresh[run]

    if config.jobs > 1:
        todo = [(s, v, r) for v, s, r, _ in runs if not (r / "eval" / "summary.json").exists()]
        train_jobs(config, data, todo, on_done=evaluate_fresh)
    summaries = []
    for variant, scene, run, seed in runs:
        done = run / "eval" / "summary.json"
        if run in fresh:
            summary = fresh[run]
        elif done.exists():
            summary = json.loads(done.read_text())
            where = variant.label + f"/{scene}" + (f"/{run.name}" if config.seeds > 1 else "")
            print(f"skip {where}: done ({done})")
            _check_beta(train_config(config, data, scene, variant, run), summary, run)
        else:
            train_variant(config, data, scene, variant, run)
            summary = evaluate_fresh(scene, variant, run)
        summaries.append({**summary, **_beta_of(summary, run), "variant": variant.label,
                          "seed": seed})  # fmt: skip
    return summaries


#: ``beta_source`` as ``config.json`` wrote it before the rules were named.
_LEGACY_BETA_SOURCES = {
    "--beta": "given",
    "hgloc.paper.DEFAULT_BETA (balanced at the paper's errors)": PAPER_BETA_SOURCE,
    "manifest default_beta (training-set spread)": "training poses",
}


def _beta_of(summary: dict, run: Path) -> dict:
    """Return the run's ``beta``, ``beta_source`` (and ``beta_note``): the summary's, else
    its ``config.json``'s (named by today's rules)."""
    if "beta_source" in summary:
        saved = summary
    else:
        path = run / "config.json"
        saved = json.loads(path.read_text()) if path.exists() else {}
    if "beta_source" not in saved:
        return {}
    source = _LEGACY_BETA_SOURCES.get(saved["beta_source"], saved["beta_source"])
    beta = {"beta": saved.get("beta"), "beta_source": source}
    return {**beta, "beta_note": PAPER_BETA_NOTE} if source == PAPER_BETA_SOURCE else beta


def _check_beta(wanted, summary: dict, run: Path) -> None:
    """Refuse a finished run whose beta came by another rule (or number) than ``wanted``'s
    (its TrainConfig): skipping it would report one beta under another's name."""
    got = _beta_of(summary, run)
    if not got:
        return
    rule = wanted.beta_rule()
    same = got["beta_source"] == rule
    if same and rule == "given":
        same = float(got["beta"]) == float(wanted.beta)
    if not same:
        asked = wanted.beta if rule == "given" else rule
        raise HglocError(
            f"{run} was trained with beta {got['beta']} ({got['beta_source']}), not the beta "
            f"asked for now ({asked}): give another --out, or the --beta it was run with"
        )


def write_report(
    out: Path, name: str, title: str, summaries: Sequence[dict], markdown: str | None = None
) -> tuple[Path, Path]:
    """Write ``OUT/<name>.md`` and ``OUT/<name>.png`` (median errors per variant and scene, as bars).

    The markdown is a table of variants x scenes unless ``markdown`` gives the text.
    """

    out.mkdir(parents=True, exist_ok=True)
    lines = [f"# {title}", "", variants_table(summaries).rstrip("\n")]
    lines += ["", protocol_note(summaries), "The paper column is filled only for the paper's "
              "own variant (ImageNet encoder, fixed-beta loss, hidden 2048, dropout 0.5, concat "
              "or sum fusion with the conv head, 224 crops, the original poses); otherwise it "
              "says which setting differs."]  # fmt: skip
    md = out / f"{name}.md"
    md.write_text(markdown if markdown is not None else "\n".join(lines) + "\n")
    png = out / f"{name}.png"
    _bar_plot(png, title, summaries)
    return md, png


def _bar_plot(path: Path, title: str, summaries: Sequence[dict]) -> None:
    """The bars: one per variant and scene, the mean over its seeds."""
    keys = ("median_translation_m", "median_rotation_deg")
    means = [{**g[0], **{k: spread([s[k] for s in g])[0] for k in keys}}
             for g in seed_groups(summaries)]  # fmt: skip
    bar_plot(path, title, means)


def run_recipe(
    doc: str, name: str, title: str, variants, *, argv=None, markdown=None,
    precision: str = "auto", run=None, config_class: type[RecipeConfig] = RecipeConfig,
) -> Path:  # fmt: skip
    """Parse a recipe's arguments, run its variants and write its report; return the table path.

    Args:
        doc: the recipe's docstring (its first line is the ``--help`` description).
        name: file stem of the outputs (``OUT/<name>.md``, ``OUT/<name>.png``).
        title: the plot's title.
        variants: ``config -> list[Variant]``.
        argv: arguments (default: ``sys.argv[1:]``).
        markdown: optional ``summaries -> str`` replacing the default table.
        precision: the recipe's ``--precision`` default.
        run: optional ``(config, variants) -> summaries`` replacing :func:`run_variants`.
        config_class: the recipe's settings, :class:`RecipeConfig` or a subclass declaring
            the recipe's own flags with :func:`hgloc.options.option`.

    Library errors (bad data, bad settings) end the recipe with one line on stderr and
    the error's exit code, not a traceback.
    """

    parser = recipe_parser(doc.strip().splitlines()[0], precision, config_class)
    try:
        config = from_args(config_class, parser.parse_args(argv))
    except ValueError as err:  # a setting the library rejects: a usage error
        print(f"{name}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    try:
        summaries = (run or run_variants)(config, variants(config))
        md, png = write_report(
            config.out, name, title, summaries, markdown(summaries) if markdown else None
        )
    except HglocError as err:
        print(f"{name}: error: {err}", file=sys.stderr)
        raise SystemExit(err.exit_code) from None
    print(md.read_text())
    print(f"wrote {md} and {png}")
    return md
