"""Running model variants over scenes and reporting them: the machinery behind ``recipes/``.

A recipe names its variants (model preset + options + training overrides) and calls
:func:`run_variants`; each (variant, scene) run lands in ``OUT/runs/<variant>/<scene>/``
with its evaluation in ``eval/``, and is skipped when its ``eval/summary.json`` exists, so
an interrupted recipe resumes where it stopped. ``--smoke`` swaps the data for a tiny
synthetic scene and the paper's sizes for tiny ones, to check a recipe end to end.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "SMOKE_MODEL",
    "SMOKE_TRAIN",
    "Variant",
    "recipe_parser",
    "resolve_data",
    "run_recipe",
    "run_variants",
    "write_report",
]


@dataclass(frozen=True)
class Variant:
    """One configuration of a comparison: a label, a preset, model options, training overrides."""

    label: str
    model: str = "hourglasssum-pose"
    options: dict = field(default_factory=dict)
    train: dict = field(default_factory=dict)


#: ``--smoke``: training overrides (tiny crops and batches, no ImageNet weights) and model
#: options (a narrow regressor) for a run of seconds.
SMOKE_TRAIN = {
    "crop_size": (32, 32),
    "batch_size": 8,
    "encoder_weights": None,
    "workers": 0,
    "eval_every": 0,
}
SMOKE_MODEL = {"hidden": 64}


def recipe_parser(description: str) -> argparse.ArgumentParser:
    """Return the argument parser every recipe shares."""
    p = argparse.ArgumentParser(
        description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    p.add_argument(
        "--data", type=Path, default=Path("cache/7scenes"), help="folder written by 'hgloc prepare'"
    )
    p.add_argument("--out", type=Path, required=True, help="output folder (runs, table, plot)")
    p.add_argument(
        "--scenes", default=None, help="comma-separated scenes (default: every prepared scene)"
    )
    p.add_argument(
        "--epochs",
        type=int,
        default=None,
        help="epochs per run (default: the paper's 120; 1 with --smoke)",
    )
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto", help="device")
    p.add_argument("--workers", type=int, default=4, help="DataLoader workers")
    p.add_argument(
        "--encoder-weights", default="imagenet", help="imagenet, none, or a state-dict file"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.add_argument(
        "--smoke", action="store_true", help="tiny synthetic end-to-end check (well under a minute)"
    )
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    return p


def resolve_data(args: argparse.Namespace) -> tuple[Path, list[str]]:
    """Return ``(data_dir, scenes)``; with ``--smoke``, render and prepare a tiny scene first."""
    if args.smoke:
        from hgloc.data.prepare import prepare
        from hgloc.synth import synth_scene

        raw, data = args.out / "smoke-raw", args.out / "smoke-data"
        if not (raw / "smokeroom" / "TestSplit.txt").exists():
            synth_scene(raw, scene="smokeroom", train_seqs=(1,), test_seqs=(2,), frames=10, seed=args.seed,
                        image_size=(48, 64), progress=False)  # fmt: skip
        prepare(raw, data, ["smokeroom"], workers=0, image_size=32, progress=False)
        return data, ["smokeroom"]
    from hgloc.data.shards import list_prepared_scenes

    scenes = [s for s in (args.scenes or "").split(",") if s] or list_prepared_scenes(args.data)
    if not scenes:
        raise SystemExit(f"no prepared scene in {args.data}: run 'hgloc prepare' first")
    return args.data, scenes


def _train_config(args, data: Path, scene: str, variant: Variant, run: Path):
    from hgloc.train import TrainConfig

    options, overrides = dict(variant.options), dict(variant.train)
    if args.smoke:
        options = {**SMOKE_MODEL, **options}
        overrides = {**SMOKE_TRAIN, **overrides}
    weights = None if str(args.encoder_weights).lower() == "none" else args.encoder_weights
    base = dict(
        data=str(data), scene=scene, out=str(run), model=variant.model, model_options=options,
        epochs=args.epochs or (1 if args.smoke else 120), encoder_weights=weights, device=args.device,
        workers=args.workers, seed=args.seed, progress=not args.no_progress,
    )  # fmt: skip
    # An interrupted run continues from its last.pt instead of starting over.
    resume = (run / "last.pt").exists()
    return TrainConfig(**{**base, "resume": resume, **overrides})


def run_variants(args: argparse.Namespace, variants: Sequence[Variant]) -> list[dict]:
    """Train and evaluate every variant on every scene (skipping finished runs); return summaries.

    Each summary gains ``variant`` (the label). Runs live in ``OUT/runs/<label>/<scene>``.
    """
    from hgloc.evaluate import evaluate
    from hgloc.train import train

    data, scenes = resolve_data(args)
    summaries = []
    for variant in variants:
        for scene in scenes:
            run = args.out / "runs" / variant.label / scene
            done = run / "eval" / "summary.json"
            if done.exists():
                summary = json.loads(done.read_text())
                print(f"skip {variant.label}/{scene}: done ({done})")
            else:
                print(f"run {variant.label}/{scene} -> {run}", flush=True)
                train(_train_config(args, data, scene, variant, run))
                device = "cpu" if args.device == "cpu" else "auto"
                summary = evaluate(
                    run / "best.pt", data, scene, run / "eval", device=device, progress=False
                )
            summaries.append({**summary, "variant": variant.label})
    return summaries


def write_report(
    out: Path, name: str, title: str, summaries: Sequence[dict], markdown: str | None = None
) -> tuple[Path, Path]:
    """Write ``OUT/<name>.md`` and ``OUT/<name>.png`` (median errors per variant and scene, as bars).

    The markdown is a table of variants x scenes unless ``markdown`` gives the text.
    """
    from hgloc.metrics import format_result

    out.mkdir(parents=True, exist_ok=True)
    lines = [f"# {title}", "", "| scene | variant | median error | mean error | within 0.25 m, 10° | frames |",
             "| --- | --- | --- | --- | ---: | ---: |"]  # fmt: skip
    for s in summaries:
        lines.append(
            f"| {s['scene']} | {s['variant']} | {format_result(s['median_translation_m'], s['median_rotation_deg'])} | "
            f"{format_result(s['mean_translation_m'], s['mean_rotation_deg'])} | "
            f"{100 * s['accuracy'].get('0.25m_10deg', float('nan')):.1f}% | {s['frames']} |"
        )
    md = out / f"{name}.md"
    md.write_text(markdown if markdown is not None else "\n".join(lines) + "\n")
    png = out / f"{name}.png"
    _bar_plot(png, title, summaries)
    return md, png


def _bar_plot(path: Path, title: str, summaries: Sequence[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    scenes = list(dict.fromkeys(s["scene"] for s in summaries))
    variants = list(dict.fromkeys(s["variant"] for s in summaries))
    by = {(s["scene"], s["variant"]): s for s in summaries}
    fig, axes = plt.subplots(1, 2, figsize=(max(6, 1.6 * len(scenes) + 3), 3.6))
    width = 0.8 / len(variants)
    for ax, key, label in zip(
        axes,
        ("median_translation_m", "median_rotation_deg"),
        ("median translation (m)", "median rotation (deg)"),
    ):
        for i, v in enumerate(variants):
            vals = [by[(sc, v)][key] if (sc, v) in by else np.nan for sc in scenes]
            ax.bar(np.arange(len(scenes)) + i * width, vals, width, label=v)
        ax.set_xticks(np.arange(len(scenes)) + 0.4 - width / 2, scenes, rotation=30)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_recipe(
    doc: str, name: str, title: str, variants, argv=None, add_arguments=None, markdown=None
) -> Path:
    """Parse a recipe's arguments, run its variants and write its report; return the table path.

    Args:
        doc: the recipe's docstring (its first line is the ``--help`` description).
        name: file stem of the outputs (``OUT/<name>.md``, ``OUT/<name>.png``).
        title: the plot's title.
        variants: ``args -> list[Variant]``.
        argv: arguments (default: ``sys.argv[1:]``).
        add_arguments: optional ``parser -> None`` adding recipe-specific flags.
        markdown: optional ``summaries -> str`` replacing the default table.
    """
    parser = recipe_parser(doc.strip().splitlines()[0])
    if add_arguments is not None:
        add_arguments(parser)
    args = parser.parse_args(argv)
    summaries = run_variants(args, variants(args))
    md, png = write_report(
        args.out, name, title, summaries, markdown(summaries) if markdown else None
    )
    print(md.read_text())
    print(f"wrote {md} and {png}")
    return md
