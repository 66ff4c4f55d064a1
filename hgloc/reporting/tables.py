"""Every table hgloc shows: ``hgloc eval``'s, the recipes', the CLI's and the demo's.

The plots are in :mod:`hgloc.reporting.plots`.

Tables (strings, markdown):

- :func:`results_table`: measured medians beside the paper's Table 1 (``hgloc eval --table``);
- :func:`variants_table`: variants x scenes with means and accuracy (the recipes' reports);
- :func:`demo_table`: the demo's result beside the mean-pose baseline;
- :func:`truth_table`: one model against several ground truths, a column each (``--truth``);
- :func:`eval_lines`, :func:`baseline_line`: what ``hgloc eval`` prints per result;
- :func:`presets_table`: ``hgloc models``' aligned columns of model presets.

Files hgloc may replace. Every writer here and in :mod:`hgloc.reporting.png` refuses to
replace a file it did not make, by the folder's record of what hgloc wrote
(:func:`hgloc.core.ownership.write_recorded`), never by the file's look: a table
that starts with one of the headers written here (:func:`is_our_table`) may be a user's copy.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from hgloc.core.ownership import write_recorded
from hgloc.metrics import format_result
from hgloc.reporting.seeds import (
    BETA_MARK,
    DIFF_MARK,
    beta_footnote,
    differs,
    seed_groups,
    seeds_line,
    spread,
    spread_result,
)

__all__ = [
    "RESULTS_HEADER",
    "VARIANTS_HEADER",
    "baseline_line",
    "demo_table",
    "eval_lines",
    "is_our_table",
    "presets_table",
    "refinement_line",
    "results_table",
    "truth_table",
    "variants_table",
    "write_table",
]

RESULTS_HEADER = "| scene | model | frames | measured | paper | within 0.25 m, 10° |"
VARIANTS_HEADER = (
    "| scene | variant | median error | paper | mean error | within 0.25 m, 10° | frames |"
)


# -- tables --------------------------------------------------------------------------------


def _paper_cell(s: dict) -> str:
    paper = s.get("paper")
    if not paper:  # the paper's variant only; else why not ("paper: not this variant (...)")
        return s.get("paper_note") or "—"
    return format_result(paper["median_translation_m"], paper["median_rotation_deg"])


def results_table(summaries: Sequence[dict]) -> str:
    """Return a markdown table of summaries: measured medians beside the paper's Table 1 row.

    Args:
        summaries: :func:`hgloc.evaluation.evaluate.evaluate`'s summaries and mean-pose
            baselines, a row each in this order.
    """
    lines = [RESULTS_HEADER, "| --- | --- | ---: | --- | --- | ---: |"]
    for s in summaries:
        acc = s["accuracy"].get("0.25m_10deg")
        lines.append(
            f"| {s['scene']} | {s['model']}{_beta_mark(s)} | {s['frames']} | "
            f"{format_result(s['median_translation_m'], s['median_rotation_deg'], unit=s.get('units', 'm'))} | {_paper_cell(s)} | "
            f"{'—' if acc is None else f'{100 * acc:.1f}%'} |"
        )
    return "\n".join(lines + _notes(beta_footnote(summaries, lambda s: s["model"]))) + "\n"


def _beta_mark(s: dict) -> str:
    return f" {BETA_MARK}" if s.get("beta_note") else ""


def _notes(*notes: str) -> list[str]:
    """The lines under a table: a blank line, then each non-empty note."""
    kept = [n for n in notes if n]
    return ["", *kept] if kept else []


def variants_table(summaries: Sequence[dict]) -> str:
    """Return the recipes' markdown table: one row per summary (which carries ``variant``).

    With several seeds of a variant and scene, one row per group instead: mean ± std over
    the seeds, :data:`~hgloc.reporting.seeds.DIFF_MARK` where it differs from the scene's
    first variant by more than both spreads.

    Args:
        summaries: the runs' evaluation summaries with ``variant`` (and ``seed``).
    """
    lines = [VARIANTS_HEADER, "| --- | --- | --- | --- | --- | ---: | ---: |"]
    if any(len(g) > 1 for g in seed_groups(summaries)):
        return _seeds_table(lines, summaries)
    for s in summaries:
        lines.append(
            f"| {s['scene']} | {s['variant']}{_beta_mark(s)} | {format_result(s['median_translation_m'], s['median_rotation_deg'], unit=s.get('units', 'm'))} | "
            f"{_paper_cell(s)} | {format_result(s['mean_translation_m'], s['mean_rotation_deg'], unit=s.get('units', 'm'))} | "
            f"{100 * s['accuracy'].get('0.25m_10deg', float('nan')):.1f}% | {s['frames']} |"
        )
    return "\n".join(lines + _notes(beta_footnote(summaries))) + "\n"


def _seeds_table(lines: list[str], summaries: Sequence[dict]) -> str:
    """:func:`variants_table` over several seeds: one row per variant and scene, mean ± std."""
    first: dict[str, list[dict]] = {}
    for g in seed_groups(summaries):
        s, unit = g[0], g[0].get("units", "m")
        ref = first.setdefault(s["scene"], g)

        def col(key, group=g):
            return [x[key] for x in group]

        marks = tuple(
            DIFF_MARK if ref is not g and differs(col(k), col(k, ref)) else ""
            for k in ("median_translation_m", "median_rotation_deg")
        )
        acc = spread([100 * x["accuracy"].get("0.25m_10deg", float("nan")) for x in g])
        lines.append(
            f"| {s['scene']} | {s['variant']}{_beta_mark(s)} | "
            f"{spread_result(col('median_translation_m'), col('median_rotation_deg'), unit, marks)} | "
            f"{_paper_cell(s)} | {spread_result(col('mean_translation_m'), col('mean_rotation_deg'), unit)} | "
            f"{acc[0]:.1f} ± {acc[1]:.1f}% | {s['frames']} |"
        )
    notes = _notes(seeds_line(summaries), beta_footnote(summaries))
    return "\n".join(lines + notes) + "\n"


def truth_table(summaries: Sequence[dict]) -> str:
    """Return a markdown table of the summaries with a ``truth`` block (``hgloc eval --truth``).

    A row per model and scene, the median errors against each pose set a column (``*`` marks
    the set the model was trained on, when every row was trained on it).

    Args:
        summaries: evaluation summaries; those without a ``truth`` block are left out.
    """
    rows = [s for s in summaries if s.get("truth")]
    sources = list(dict.fromkeys(src for s in rows for src in s["truth"]["sources"]))

    def head(src: str) -> str:
        trained = {s["truth"]["trained_on"] for s in rows}
        return f"truth: {src}" + (" *" if trained == {src} else "")

    lines = [
        "| scene | model | frames | " + " | ".join(map(head, sources)) + " |",
        "| --- | --- | ---: |" + " --- |" * len(sources),
    ]
    for s in rows:
        cells = []
        for src in sources:
            r = s["truth"]["sources"].get(src)
            cells.append(
                "—"
                if r is None
                else format_result(
                    r["median_translation_m"], r["median_rotation_deg"], unit=s.get("units", "m")
                )
            )
        lines.append(f"| {s['scene']} | {s['model']} | {s['frames']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def demo_table(scene: str, summary: dict, baseline: dict) -> str:
    """Return the demo's markdown table: the model beside the training set's mean pose.

    Args:
        scene: the scene's name, the rows' first cell.
        summary: the demo model's evaluation summary.
        baseline: the mean-pose baseline's summary of the same scene (the ratios' reference).
    """
    ratio_t = summary["median_translation_m"] / baseline["median_translation_m"]
    ratio_r = summary["median_rotation_deg"] / baseline["median_rotation_deg"]
    return (
        "\n".join(
            [
                "| scene | method | median error | vs mean pose |",
                "| --- | --- | --- | --- |",
                f"| {scene} | hourglasssum-pose (demo) | "
                f"{format_result(summary['median_translation_m'], summary['median_rotation_deg'], unit=summary.get('units', 'm'))} | "
                f"{ratio_t:.2f}x, {ratio_r:.2f}x |",
                f"| {scene} | mean pose of training set | "
                f"{format_result(baseline['median_translation_m'], baseline['median_rotation_deg'])} | 1.00x, 1.00x |",
            ]
        )
        + "\n"
    )


def eval_lines(summary: dict) -> list[str]:
    """Return what ``hgloc eval`` prints for one summary (without a newline each).

    A mean-pose baseline (a summary without ``checkpoint``) gets :func:`baseline_line`.

    Args:
        summary: one evaluation's summary (with its refinement, uncertainty, truth and
            outputs, where present), or a baseline's.
    """
    s = summary
    if "checkpoint" not in s:
        return [baseline_line(s)]
    ref = f"   (paper: {_paper_cell(s)})" if s.get("paper") else ""
    ref = ref or (f"   ({s['paper_note']})" if s.get("paper_note") else "")
    lines = [
        f"{s['scene']:<12} {s['model']:<20} "
        f"{format_result(s['median_translation_m'], s['median_rotation_deg'], unit=s.get('units', 'm'))}{ref}",
        f"  checkpoint epoch {s['checkpoint_epoch']}, selected on: {s['selected_on']}",
    ]
    if s.get("beta_note"):
        lines.append(f"  beta {s.get('beta')}: {s['beta_note']}")
    if s.get("refinement"):
        r = s["refinement"]
        net = r["network"]
        lines.append(
            f"  {refinement_line(r)}; the network alone: "
            f"{format_result(net['median_translation_m'], net['median_rotation_deg'], unit=s.get('units', 'm'))}"
        )
    u = s.get("uncertainty")
    if u:
        curve = u["sparsification"]
        c25 = u.get("most_certain_25pct", {})

        def num(v, unit):
            return "n/a" if v is None else f"{v:.3f}{unit}"

        lines.append(
            f"  uncertainty ({u['samples']} dropout samples): Spearman(spread, error) "
            f"translation {num(u['spearman_translation'], '')}, rotation "
            f"{num(u['spearman_rotation'], '')}; most certain 25%: "
            f"{num(c25.get('translation_m'), ' m')}, {num(c25.get('rotation_deg'), '°')} "
            f"(all: {num(curve['translation_m']['by_spread'][-1], ' m')}, "
            f"{num(curve['rotation_deg']['by_spread'][-1], '°')})"
        )
    if s.get("truth"):
        lines += ["  " + line for line in truth_table([s]).splitlines()]
    if s.get("outputs"):
        lines.append("  wrote " + ", ".join(s["outputs"]))
    return lines


def baseline_line(baseline: dict) -> str:
    """Return what ``hgloc eval --baseline`` prints for a mean-pose baseline summary.

    Args:
        baseline: :func:`hgloc.evaluation.baseline.mean_pose_baseline`'s summary.
    """
    b = baseline
    return (
        f"{b['scene']:<12} {'mean-pose':<20} "
        f"{format_result(b['median_translation_m'], b['median_rotation_deg'])}"
    )


def presets_table(rows: Sequence[dict]) -> str:
    """Return rows of equal keys (``hgloc.models.describe_presets()``) as aligned text columns.

    None is shown as ``-`` and integers with thousands separators; trailing spaces are cut.

    Args:
        rows: dicts with the same keys in the same order (the first row's are the header).
    """
    if not rows:
        return ""

    def cell(v) -> str:
        return "-" if v is None else f"{v:,}" if isinstance(v, int) else str(v)

    keys = list(rows[0].keys())
    width = {k: max(len(k), *(len(cell(r[k])) for r in rows)) for k in keys}
    lines = ["  ".join(k.ljust(width[k]) for k in keys).rstrip()]
    lines += ["  ".join(cell(r[k]).ljust(width[k]) for k in keys).rstrip() for r in rows]
    return "\n".join(lines) + "\n"


def is_our_table(path) -> bool:
    """Whether ``path`` is a markdown table hgloc wrote (it starts with one of the headers here).

    Also true for a recipe report (``# title`` then the variants table).

    Args:
        path: the file to look at (a missing, unreadable or non-UTF-8 one is not).
    """
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return False
    try:
        lines = head.decode("utf-8").splitlines()
    except UnicodeDecodeError:
        return False
    firsts = [line for line in lines[:3] if line.strip()]
    return any(line in (RESULTS_HEADER, VARIANTS_HEADER) for line in firsts)


def write_table(path, text: str) -> Path:
    """Write a table atomically and record it, refusing a file hgloc did not write.

    Args:
        path: the file to write; returned.
        text: the table (markdown).

    Raises:
        HglocError: ``path`` exists and hgloc's record does not list it unchanged (a
            checkpoint, a note, a table of an hgloc without the record...), or is a folder.
    """
    return write_recorded(
        path,
        lambda p: p.write_text(text, encoding="utf-8"),
        what="a results table written by hgloc",
    )


def refinement_line(summary: dict) -> str:
    """Return the printed line of a refinement summary: accepted poses, inliers, cost.

    Args:
        summary: :func:`hgloc.inference.refinement.refinement_summary`'s block.
    """
    others = ", ".join(f"{k} {v}" for k, v in summary["reasons"].items() if v and k != "accepted")
    inl = summary["median_inliers"]
    cost = summary["seconds_per_query"]
    return (
        f"refined: {summary['accepted']}/{summary['queries']} poses accepted"
        + (f" (kept the network's: {others})" if others else "")
        + (f", median {inl:.0f} inliers" if inl is not None and inl == inl else "")
        + (f", {cost:.2f} s/query" if cost is not None else "")
    )
