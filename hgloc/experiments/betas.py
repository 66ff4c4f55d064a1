"""The beta a finished run was trained with, and the check that it is the beta asked for now.

A finished run is skipped (:func:`hgloc.experiments.recipe.run_runs`) only when its beta came
by the rule (or is the number) asked for now.
"""

from __future__ import annotations

import json
from pathlib import Path

from hgloc.core.errors import HglocError
from hgloc.paper import PAPER_BETA_NOTE, PAPER_BETA_SOURCE

__all__ = ["beta_of", "check_beta"]


#: ``beta_source`` as ``config.json`` wrote it before the rules were named.
_LEGACY_BETA_SOURCES = {
    "--beta": "given",
    "hgloc.paper.DEFAULT_BETA (balanced at the paper's errors)": PAPER_BETA_SOURCE,
    "manifest default_beta (training-set spread)": "training poses",
}


def beta_of(summary: dict, run: Path) -> dict:
    """Return the run's ``beta``, ``beta_source`` (and ``beta_note``), or ``{}`` if unrecorded.

    They are the summary's, else its ``config.json``'s, the source named by today's rules
    (``config.json`` files of older hgloc spell them otherwise).

    Args:
        summary: the run's evaluation summary (``RUN/eval/summary.json``).
        run: the run folder, holding ``config.json``.
    """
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


def check_beta(wanted, summary: dict, run: Path) -> None:
    """Refuse a finished run whose beta came by another rule (or number) than ``wanted``'s.

    Skipping it would report one beta under another's name. A run that recorded no beta
    passes.

    Args:
        wanted: the run's :class:`~hgloc.training.config.TrainConfig` as asked for now.
        summary: the finished run's evaluation summary.
        run: the run folder.

    Raises:
        HglocError: the beta differs, naming both.
    """
    got = beta_of(summary, run)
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
