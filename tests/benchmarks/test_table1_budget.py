"""benchmarks.table1_budget: the projection arithmetic."""

from __future__ import annotations

import pytest


def test_table1_budget_projection_arithmetic():
    """The issue's figures: 2,500 img/s and a 3.6 s last.pt every epoch is 1,680 writes."""
    budget = pytest.importorskip("benchmarks.table1_budget")
    rates = {
        "step": dict.fromkeys(budget.MODELS, 2500.0),
        "loader_per_worker": 1000.0,
        "last_pt_s": 3.6,
        "final_pt_s": 1.2,
        "eval": 5000.0,
        "eval_fixed_s": 2.0,
        "setup": dict.fromkeys(budget.MODELS, 10.0),
    }
    before = budget.project(rates, every_min=None)
    after = budget.project(rates, every_min=10.0)
    assert sum(n for n, _ in budget.SPLITS.values()) * 120 * 2 == 6_240_000
    assert before["compute"] == pytest.approx(6_240_000 / 2500)
    assert before["checkpoints"] == pytest.approx(14 * 120 * 3.6 + 14 * 1.2)
    # No run of 120 epochs lasts 10 minutes at this rate: one last.pt each, at the end.
    assert after["checkpoints"] == pytest.approx(14 * (3.6 + 1.2))
    assert before["data"] == 0.0  # 4 workers x 1000 img/s keep up with 2500 img/s
    assert after["total"] < 3600 < before["total"]
    # Two jobs on one GPU hide everything but the GPU's own work.
    two = budget.project(rates, every_min=10.0, jobs=2, gpus=1)
    assert after["compute"] <= two["total"] < after["total"]
