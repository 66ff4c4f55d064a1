"""Numbers with their spread over seeds, the marks the tables show, and the beta footnote.

Runs of several seeds (``--seeds N`` of the recipes) are grouped, and the tables show their
mean ± std, cells and marks.

A difference between two variants is marked only when it exceeds both spreads: ``|mean_a -
mean_b| > std_a`` and ``> std_b`` (sample standard deviations over the seeds; never with a
single seed, which has no spread to compare with).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from hgloc.paper import PAPER_BETA_NOTE, PAPER_BETA_SOURCE

__all__ = [
    "BETA_MARK",
    "DIFF_MARK",
    "beta_footnote",
    "differs",
    "seed_groups",
    "seeds_line",
    "spread",
    "spread_result",
]

#: Marks a cell whose difference from the reference variant exceeds both spreads.
DIFF_MARK = "*"
#: Marks a run whose beta was derived from the paper's test results (``--beta paper``).
BETA_MARK = "†"


def seed_groups(summaries: Sequence[dict]) -> list[list[dict]]:
    """Return the summaries grouped by ``(scene, variant)``, groups in first-seen order.

    Args:
        summaries: evaluation summaries; one without ``variant`` is grouped by its ``model``.
    """
    groups: dict[tuple, list[dict]] = {}
    for s in summaries:
        groups.setdefault((s["scene"], s.get("variant", s.get("model"))), []).append(s)
    return list(groups.values())


def spread(values: Sequence[float]) -> tuple[float, float]:
    """Return ``(mean, sample std)`` of ``values`` (std 0 for a single value).

    Args:
        values: at least one number.
    """
    vals = [float(v) for v in values]
    mean = sum(vals) / len(vals)
    if len(vals) < 2:
        return mean, 0.0
    return mean, math.sqrt(sum((v - mean) ** 2 for v in vals) / (len(vals) - 1))


def differs(a: Sequence[float], b: Sequence[float]) -> bool:
    """Whether the means of ``a`` and ``b`` differ by more than both spreads (2+ values each).

    Args:
        a: one variant's values over its seeds.
        b: the other's.
    """
    if len(a) < 2 or len(b) < 2:
        return False
    (ma, sa), (mb, sb) = spread(a), spread(b)
    return abs(ma - mb) > sa and abs(ma - mb) > sb


def spread_result(ts, rs, unit: str = "m", marks: tuple[str, str] = ("", "")) -> str:
    """Return a cell ``"0.30 ± 0.02m, 12.34 ± 1.10°"``: mean ± std of translations and rotations.

    Args:
        ts: the translation errors over the seeds, in ``unit``.
        rs: the rotation errors over the seeds, degrees; None or NaN ones are left out (none
            left: ``N/A``).
        unit: the translation unit; ``m`` is written without a space, another with one.
        marks: appended to the translation part and the rotation part (:data:`DIFF_MARK`).
    """
    (mt, st), sep = spread(ts), "" if unit == "m" else " "
    cell = f"{mt:.2f} ± {st:.2f}{sep}{unit}{marks[0]}"
    rots = [r for r in rs if r is not None and not math.isnan(r)]
    if not rots:
        return f"{cell}, N/A"
    mr, sr = spread(rots)
    return f"{cell}, {mr:.2f} ± {sr:.2f}°{marks[1]}"


def seeds_line(summaries: Sequence[dict]) -> str:
    """Return the sentence that says what a cell over seeds is, or "" for one seed per run.

    Args:
        summaries: the runs' evaluation summaries (with ``seed``).
    """
    groups = seed_groups(summaries)
    n = max((len(g) for g in groups), default=1)
    if n < 2:
        return ""
    seeds = sorted({s.get("seed") for s in summaries}, key=str)
    return (
        f"Each cell: mean ± std over N = {n} seeds ({', '.join(map(str, seeds))}) of the runs' "
        f"errors. {DIFF_MARK}: differs from the scene's first variant by more than both spreads."
    )


def beta_footnote(
    summaries: Sequence[dict], name=lambda s: s.get("variant", s.get("model"))
) -> str:
    """Return the footnote naming the runs whose beta came from the paper's test results, or "".

    Args:
        summaries: the runs' evaluation summaries (with ``beta_source``).
        name: a summary's label in the footnote (default: its ``variant``, else ``model``).
    """
    marked = [s for s in summaries if s.get("beta_source") == PAPER_BETA_SOURCE]
    if not marked:
        return ""
    runs = ", ".join(dict.fromkeys(f"{name(s)}/{s['scene']}" for s in marked))
    return f"{BETA_MARK} {PAPER_BETA_NOTE} (--beta paper): {runs}."
