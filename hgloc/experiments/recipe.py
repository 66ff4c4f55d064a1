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

from hgloc.core.devices import DEVICES
from hgloc.core.errors import HglocError
from hgloc.core.lazy import load_plugins
from hgloc.core.options import (
    HelpFormatter,
    add_options,
    at_least,
    check_fields,
    from_args,
    option,
    parse_size,
)
from hgloc.core.progress import progress_option
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.data.prepare.schema import list_prepared_scenes
from hgloc.data.readers.formats import DEFAULT_FORMAT, get_format
from hgloc.experiments.betas import beta_of, check_beta
from hgloc.experiments.launch import LaunchOptions, launch
from hgloc.experiments.runs import Run, RunsPending, evaluate_one, train_one
from hgloc.experiments.slurm import check_recipe_folder
from hgloc.experiments.variants import (
    SMOKE_EPOCHS,
    SMOKE_TRAIN,
    Variant,
    seed_runs,
    train_config,
)
from hgloc.models.encoders import check_encoder
from hgloc.paper import BATCH_SIZE, CROP_SIZE, EPOCHS
from hgloc.reporting.plots import bar_plot
from hgloc.reporting.seeds import seed_groups, spread
from hgloc.reporting.tables import variants_table
from hgloc.synth import synth_scene
from hgloc.synth.writer import LAYOUTS, TEST_LIST
from hgloc.training.config import parse_beta
from hgloc.training.precision import PRECISIONS

__all__ = [
    "RecipeConfig",
    "evaluate_run",
    "finish_runs",
    "recipe_parser",
    "protocol_note",
    "recipe_run",
    "resolve_data",
    "run_recipe",
    "run_runs",
    "run_variants",
    "train_variant",
    "write_report",
]


@dataclass(frozen=True)
class RecipeConfig(LaunchOptions):
    """The options every recipe shares (its ``--help``).

    A recipe with flags of its own subclasses it (``recipes/beta_grid.py``'s ``--betas``) and
    passes the subclass to :func:`run_recipe`. ``None`` settings mean the paper's value, or ``--smoke``'s: the
    ``resolved_*`` methods say which. The launcher's options (``--launcher``, ``--slurm-*``)
    come from :class:`~hgloc.experiments.launch.LaunchOptions`.
    """

    out: Path = option(help="output folder (runs, table, plot)")
    data: Path = option(Path("cache/7scenes"), help="folder written by 'hgloc prepare'")
    scenes: str | None = option(None, help="comma-separated scenes (default: every prepared scene)")
    epochs: int | None = option(
        None, help=f"epochs per run (default: the paper's {EPOCHS}; {SMOKE_EPOCHS} with --smoke)"
    )
    device: str = option("auto", choices=DEVICES, help="device")
    workers: int = option(4, help="DataLoader workers")
    encoder_weights: str = option("imagenet", help="imagenet, none, or a state-dict file")
    encoder: str | None = option(
        None,
        check=lambda name, value: value if value is None else check_encoder(name, value),
        help="every variant's encoder, as 'hgloc train --encoder' takes it (default: each "
        "variant's own, the paper's resnet34; 'hgloc models' lists them)",
    )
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
        DEFAULT_FORMAT,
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
        check=at_least(1, "a positive integer"),
        help="runs per variant and scene, seeds --seed .. --seed+N-1 (with N > 1 in "
        "OUT/runs/<variant>/<scene>/seed-K); tables then show mean ± std over the N seeds",
    )
    collect: bool = option(
        False,
        help="submit nothing: build the table from the finished runs of --out and list "
        "the others (queued, running, failed with their logs); see docs/cluster.md",
    )
    recipe: str = option("recipe", cli=False, help="the recipe's name (run_recipe sets it)")

    def __post_init__(self):
        """Check the launcher's options and these, and make ``out`` and ``data`` paths.

        Raises:
            ValueError: a field its option refuses, ``jobs`` below 1, or ``gpus`` that are
                not CUDA device ids.
        """
        super().__post_init__()
        fix = object.__setattr__
        fix(self, "out", Path(self.out))
        fix(self, "data", Path(self.data))
        check_fields(self)  # --seeds, --device, --precision, ... (their option(check=...), choices)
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
    """Return the argument parser of a recipe: the options of ``config_class``.

    Args:
        description: the ``--help`` description (the recipe docstring's first line).
        precision: the recipe's ``--precision`` default.
        config_class: :class:`RecipeConfig`, or a subclass adding the recipe's own options.
    """
    load_plugins(strict=False)  # HGLOC_PLUGINS' launchers, encoders, formats: choices too
    p = argparse.ArgumentParser(
        description=description, formatter_class=HelpFormatter, allow_abbrev=False
    )
    return add_options(p, config_class, defaults={"precision": precision})


def resolve_data(config: RecipeConfig) -> tuple[Path, list[str]]:
    """Return ``(data_dir, scenes)``; with ``--smoke``, render and prepare a tiny scene first.

    Args:
        config: the recipe's options: ``data`` and ``scenes`` (none: every prepared scene), or
            ``smoke``.

    Raises:
        SystemExit: no prepared scene in ``data``.
    """
    if config.smoke:
        return _smoke_data(config), ["smokeroom"]
    scenes = config.scene_list() or list_prepared_scenes(config.data)
    if not scenes:
        raise SystemExit(f"no prepared scene in {config.data}: run 'hgloc prepare' first")
    return config.data, scenes


def _smoke_data(config: RecipeConfig) -> Path:
    """Render the ``--smoke`` scene in ``--smoke-layout`` and prepare it; return the data folder."""
    layout = config.smoke_layout
    fmt = get_format(layout)
    suffix = "" if layout == DEFAULT_FORMAT else f"-{layout}"
    raw, data = config.out / f"smoke-raw{suffix}", config.out / f"smoke-data{suffix}"
    if config.collect or config.dry_run:  # nothing trains here: write nothing
        return data
    # the test split's file: the dataset's own (TestSplit.txt...), else synth's test list
    marker = fmt.markers[-1] if fmt.markers else TEST_LIST
    if not (raw / "smokeroom" / marker).exists():
        synth_scene(
            raw,
            scene="smokeroom",
            train_seqs=(1,),
            test_seqs=(2,),
            frames=10,
            seed=config.seed,
            image_size=(48, 64),
            progress="off",
            layout=layout,
            overwrite=True,
        )
    listed = not fmt.test_split  # the split comes from --test-list
    split = {"test_list": raw / "smokeroom" / "test_images.txt"} if listed else {}
    root = raw / "smokeroom" if split else raw
    prepare(
        PrepareConfig(
            root=root,
            out=data,
            scenes=["smokeroom"],
            format=layout,
            workers=0,
            image_size=config.image_size,
            progress="off",
            **split,
        )
    )
    return data


def evaluate_run(config: RecipeConfig, data: Path, scene: str, run: Path) -> dict:
    """Evaluate ``run``'s ``final.pt`` on ``scene``'s test split into ``run/eval``.

    Args:
        config: the recipe's options (the evaluation's device).
        data: the prepared dataset folder.
        scene: the scene to evaluate on.
        run: the run folder, holding ``final.pt``.

    Returns:
        The summary (:func:`hgloc.evaluation.evaluate.evaluate`'s).
    """
    return evaluate_one(recipe_run(config, data, scene, Variant(scene), Path(run)))


def train_variant(config: RecipeConfig, data: Path, scene: str, variant: Variant, run: Path):
    """Train ``variant`` on ``scene`` into ``run`` unless its ``final.pt`` exists; return ``run``.

    Args:
        config: the recipe's options.
        data: the prepared dataset folder.
        scene: the scene to train on.
        variant: what to train.
        run: the run folder (a ``last.pt`` there is resumed).

    Raises:
        Preempted: a signal stopped the training after it wrote ``last.pt``; rerunning the
            recipe resumes it.
    """
    return train_one(recipe_run(config, data, scene, variant, Path(run), evaluate=False))


def protocol_note(summaries: Sequence[dict]) -> str:
    """Return the sentence a report needs: what was selected, and on which frames.

    Args:
        summaries: the runs' evaluation summaries (their ``checkpoint_epoch`` and
            ``selected_on``).
    """
    epochs = sorted({str(s.get("checkpoint_epoch")) for s in summaries})
    chosen = sorted({str(s.get("selected_on")) for s in summaries})
    return (
        f"Reported: each run's checkpoint at epoch {', '.join(epochs)} (selected on: "
        f"{'; '.join(chosen)}), evaluated on the whole test split of each scene. "
        "No choice was made on the test split."
    )


def run_variants(config: RecipeConfig, variants: Sequence[Variant]) -> list[dict]:
    """Train and evaluate every variant on every scene (skipping finished runs); return summaries.

    Runs live in ``OUT/runs/<label>/<scene>`` (``.../seed-K`` with ``--seeds N``, N > 1);
    :func:`run_runs` does them by the recipe's launcher.

    Args:
        config: the recipe's options.
        variants: the variants to compare.

    Raises:
        RunsPending: as :func:`run_runs`.
    """
    data, scenes = resolve_data(config)
    return run_runs(config, data, seed_runs(config, variants, scenes))


def recipe_run(
    config: RecipeConfig,
    data: Path,
    scene: str,
    variant: Variant,
    folder: Path,
    evaluate: bool = True,
) -> Run:
    """Return the :class:`~hgloc.experiments.launch.Run` of ``variant`` on ``scene``.

    Its name is ``folder`` under ``OUT/runs`` (else ``<label>/<scene>``).

    Args:
        config: the recipe's options.
        data: the prepared dataset folder.
        scene: the scene to train (and evaluate) on.
        variant: what to train.
        folder: the run folder.
        evaluate: evaluate ``final.pt`` into ``folder/eval`` after training.
    """
    runs = config.out / "runs"
    name = folder.relative_to(runs).as_posix() if folder.is_relative_to(runs) else None
    name = name or f"{variant.label}/{scene}"
    train = train_config(config, data, scene, variant, folder)
    return Run(name, train, evaluate=evaluate, eval_device=config.eval_device())


def run_runs(config: RecipeConfig, data: Path, items) -> list[dict]:
    """Train and evaluate ``items`` by the recipe's launcher; return their summaries in order.

    The launcher is :func:`hgloc.experiments.launch.launch`'s; finished runs are skipped.

    Each summary gains ``variant`` (the label), ``seed``, and the run's ``beta`` and
    ``beta_source`` (from its ``config.json`` for runs evaluated before summaries had them).

    Args:
        config: the recipe's options.
        data: the prepared dataset folder.
        items: ``(variant, scene, folder, seed)`` per run, as :func:`seed_runs` lists them.

    Raises:
        HglocError: a finished run was trained with another beta rule than asked now.
        RunsPending: with ``--launcher slurm``: runs submitted or not finished yet (the
            finished ones' summaries travel with it, for ``--collect``'s table).
    """
    runs = [
        (recipe_run(config, data, scene, variant, folder), variant, seed)
        for variant, scene, folder, seed in items
    ]
    return finish_runs(config, runs)


def finish_runs(config: RecipeConfig, runs: Sequence[tuple[Run, Variant, int]]) -> list[dict]:
    """:func:`run_runs` for runs already made: ``(run, variant, seed)``; one launch for all.

    Args:
        config: the recipe's options (the launcher's).
        runs: ``(run, variant, seed)`` per run; the summaries come back in this order.

    Raises:
        HglocError: a finished run was trained with another beta rule than asked now.
        RunsPending: as :func:`run_runs`.
    """
    done = {}
    for run, _, _ in runs:
        if run.done():
            done[run.folder] = json.loads((run.folder / "eval" / "summary.json").read_text())
            print(f"skip {run.name}: done ({run.folder / 'eval' / 'summary.json'})")
            check_beta(run.train, done[run.folder], run.folder)
    pending = None
    try:
        done.update(
            launch(config, [r for r, _, _ in runs if not r.done()], config.out, config.recipe)
        )
    except RunsPending as err:
        pending = err
    summaries = [
        {**done[r.folder], **beta_of(done[r.folder], r.folder), "variant": v.label, "seed": seed}
        for r, v, seed in runs
        if r.folder in done
    ]
    if pending is not None:
        raise RunsPending(str(pending), summaries, pending.failed) from None
    return summaries


def write_report(
    out: Path, name: str, title: str, summaries: Sequence[dict], markdown: str | None = None
) -> tuple[Path, Path]:
    """Write ``OUT/<name>.md`` and ``OUT/<name>.png`` (median errors per variant and scene).

    The markdown is a table of variants x scenes unless ``markdown`` gives the text; the
    plot has a bar per variant and scene, the mean over its seeds.

    Args:
        out: the recipe's output folder (created if missing).
        name: file stem of the outputs.
        title: the report's heading and the plot's title.
        summaries: the runs' evaluation summaries (with ``variant`` and ``seed``).
        markdown: the report's whole text instead of the table, or None.

    Returns:
        The paths ``(md, png)``.
    """
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"# {title}", "", variants_table(summaries).rstrip("\n")]
    lines += [
        "",
        protocol_note(summaries),
        "The paper column is filled only for the paper's "
        "own variant (ImageNet ResNet34 encoder, fixed-beta loss, hidden 2048, dropout 0.5, concat "
        "or sum fusion with the conv head, 224 crops, the original poses); otherwise it "
        "says which setting differs.",
    ]
    md = out / f"{name}.md"
    md.write_text(markdown if markdown is not None else "\n".join(lines) + "\n")
    png = out / f"{name}.png"
    _bar_plot(png, title, summaries)
    return md, png


def _bar_plot(path: Path, title: str, summaries: Sequence[dict]) -> None:
    """The bars: one per variant and scene, the mean over its seeds."""
    keys = ("median_translation_m", "median_rotation_deg")
    means = [
        {**g[0], **{k: spread([s[k] for s in g])[0] for k in keys}} for g in seed_groups(summaries)
    ]
    bar_plot(path, title, means)


def run_recipe(
    doc: str,
    name: str,
    title: str,
    variants,
    *,
    argv=None,
    markdown=None,
    precision: str = "auto",
    run=None,
    config_class: type[RecipeConfig] = RecipeConfig,
) -> Path:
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
            the recipe's own flags with :func:`hgloc.core.options.option`.

    Library errors (bad data, bad settings) end the recipe with one line on stderr and
    the error's exit code, not a traceback.
    """
    parser = recipe_parser(doc.strip().splitlines()[0], precision, config_class)
    try:
        config = from_args(config_class, parser.parse_args(argv), recipe=name)
    except ValueError as err:  # a setting the library rejects: a usage error
        print(f"{name}: error: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    try:
        if config.collect:
            check_recipe_folder(config.out, name)
        try:
            summaries, pending = (run or run_variants)(config, variants(config)), None
        except RunsPending as err:  # --launcher slurm: submitted, or not all finished yet
            summaries, pending = err.summaries if config.collect else [], err
        if summaries:
            md, png = write_report(
                config.out, name, title, summaries, markdown(summaries) if markdown else None
            )
    except HglocError as err:
        print(f"{name}: error: {err}", file=sys.stderr)
        raise SystemExit(err.exit_code) from None
    if summaries:
        print(md.read_text())
        print(f"wrote {md} and {png}" + (" (the finished runs only)" if pending else ""))
    if pending is not None:
        print(pending)
        if pending.exit_code:
            raise SystemExit(pending.exit_code)
        return md if summaries else None
    return md
