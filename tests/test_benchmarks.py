"""The benchmarks run end to end at tiny sizes (the timings themselves are never asserted).

The prepared device check runs as a CPU dry run, so a session with a GPU can use it as is;
the model benchmark reports ratios to its baseline.
"""

from __future__ import annotations

import json

import pytest


@pytest.mark.slow
def test_gpu_check_dry_run(tmp_path):
    gpu_check = pytest.importorskip("benchmarks.gpu_check")
    report = gpu_check.main(["--device", "cpu", "--quick", "--out", str(tmp_path / "g.json")])
    saved = json.loads((tmp_path / "g.json").read_text())
    assert saved["device"]["device"] == "cpu"
    assert [r["variant"] for r in report["train_step"]][:2] == [
        "adam default (baseline)",
        "adam fused",
    ]
    assert saved["end_to_end"]["precision"] == "fp32" and saved["end_to_end"]["eval_frames"] == 6
    budget = saved["table1_budget"]
    assert budget["note"].startswith("NOTE: measured at batch 8, crop 32")
    before, after = budget["projection"][0], budget["projection"][-1]
    assert before["last.pt"].startswith("every epoch") and after["last.pt"].startswith("every 10")
    assert after["checkpoints"] < before["checkpoints"]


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


@pytest.mark.filterwarnings("ignore:ResNet34 encoder initialised randomly")
def test_model_benchmark_main_small(capsys):
    bench = pytest.importorskip(
        "benchmarks.model", reason="run as `python -m pytest` from the repo"
    )
    rows = bench.main(["--batch", "2", "--size", "32", "--iters", "1", "--warmup", "0"])
    assert [r["model"] for r in rows][0] == bench.BASELINE
    assert {r["model"] for r in rows} >= {"resnet34-pose", "hourglass-pose", "hourglasssum-pose"}
    assert rows[0]["ratio"] == 1.0
    assert all(r["images_per_s"] > 0 and r["gflops_per_image"] > 0 for r in rows)
    assert "ratio" in capsys.readouterr().out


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
