"""benchmarks.model at tiny sizes (ratios to the baseline; timings never asserted)."""

from __future__ import annotations

import pytest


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
