"""The benchmarks run end to end at tiny sizes (the timings themselves are never asserted).

The prepared device check runs as a CPU dry run, so a session with a GPU can use it as is;
the model benchmark reports ratios to its baseline.
"""

from __future__ import annotations

import pytest


def test_shared_timing_rows_and_table(capsys):
    """benchmarks.fastest keeps each case's fastest run; case_rows and print_rows report them."""
    bench = pytest.importorskip("benchmarks")
    case_rows, fastest, print_rows = bench.case_rows, bench.fastest, bench.print_rows
    calls = {"base": 0, "slow": 0}

    def base():
        calls["base"] += 1

    def slow():
        calls["slow"] += 1
        sum(range(20000))

    best = fastest({"base": base, "slow": slow}, iters=3)
    assert calls == {"base": 4, "slow": 4}  # one warm-up, then three timed turns each
    assert 0 < best["base"] < best["slow"]
    speed = case_rows(best, 2, "base")
    cost = case_rows(best, 2, "base", ratio="cost")
    assert [r["case"] for r in speed] == ["base", "slow"] and speed[0]["ratio"] == 1.0
    assert speed[1]["ratio"] < 1 < cost[1]["ratio"]
    assert speed[1]["images_per_s"] == 2 / best["slow"]
    print_rows(
        [{"name": "a", "v": 1.5, "r": 2.0}],
        [("name", "name", "4s"), ("v", "v", "5.1f"), ("x", "r", "4.2fx")],
    )
    assert capsys.readouterr().out.splitlines() == ["name     v     x", "a      1.5 2.00x"]
