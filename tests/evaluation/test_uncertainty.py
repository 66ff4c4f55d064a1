"""hgloc.evaluation.uncertainty: the statistics of the Monte Carlo dropout spread, and eval --samples."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from hgloc.evaluation.uncertainty import (
    MAX_SAMPLES,
    sparsification,
    spearman,
    uncertainty_summary,
)
from tests.helpers import REPO


def test_spearman_matches_scipy():
    stats = pytest.importorskip("scipy.stats")
    g = np.random.default_rng(0)
    x = g.normal(size=200)
    y = x + g.normal(size=200)
    assert abs(spearman(x, y) - stats.spearmanr(x, y).statistic) < 1e-12
    xt, yt = np.round(x, 1), np.round(y, 0)  # many ties
    assert abs(spearman(xt, yt) - stats.spearmanr(xt, yt).statistic) < 1e-12
    xn = x.copy()
    xn[:5] = np.nan  # non-finite pairs are left out
    ok = np.isfinite(xn)
    assert abs(spearman(xn, y) - stats.spearmanr(xn[ok], y[ok]).statistic) < 1e-12
    assert math.isnan(spearman([1.0, 1.0, 1.0], [1.0, 2.0, 3.0]))
    assert math.isnan(spearman([1.0, 2.0], [1.0, 2.0]))


def test_sparsification_and_summary():
    err = torch.tensor([1.0, 2.0, 3.0, 4.0, 100.0, float("nan"), 5.0, 6.0, 7.0, 8.0])
    spread = torch.tensor([0.1, 0.2, 0.3, 0.4, 9.0, 0.05, 0.5, 0.6, 0.7, 0.8])
    curve = sparsification(err, spread, [0.1, 0.2, 0.5, 1.0])
    assert curve[0] == math.inf  # the NaN error (most certain here) counts as infinitely bad
    assert curve[1] == math.inf  # median of (inf, 1)
    assert curve[2] == 3.0 and curve[3] == 5.5
    oracle = sparsification(err, err, [0.1, 1.0])
    assert oracle == [1.0, 5.5]
    s = uncertainty_summary(err, err, spread, spread, samples=5, seed=0)
    assert s["samples"] == 5 and len(s["sparsification"]["fractions"]) == 10
    assert s["sparsification"]["translation_m"]["by_spread"][-1] == 5.5
    assert s["sparsification"]["translation_m"]["by_spread"][0] == math.inf
    assert s["spearman_translation"] == 1.0  # NaN errors are left out of the correlation
    assert s["most_certain_25pct"]["translation_m"] == sparsification(err, spread, [0.3])[0]


_MEASURE = (
    "import resource, subprocess, sys\n"
    "subprocess.run([sys.executable, '-m', 'hgloc', *sys.argv[1:]], check=True)\n"
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
)


def _peak_rss_mb(args: list[str]) -> float:
    """The peak RSS (MB) of ``python -m hgloc ARGS``: RUSAGE_CHILDREN of a fresh parent."""
    done = subprocess.run(
        [sys.executable, "-c", _MEASURE, *args],
        check=True,
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    return int(done.stdout.split()[-1]) / 1024


def test_eval_memory_does_not_grow_with_samples(tiny_data, tiny_run, tmp_path):
    """Peak RSS of ``eval --samples 1000`` stays within 100 MB of ``--samples 10`` (chunks)."""
    data, scene = tiny_data
    base = [
        "eval",
        "--checkpoint",
        str(tiny_run / "final.pt"),
        "--data",
        str(data),
        "--scene",
        scene,
        "--device",
        "cpu",
        "--progress",
        "off",
    ]
    small = _peak_rss_mb([*base, "--out", str(tmp_path / "s10"), "--samples", "10"])
    large = _peak_rss_mb([*base, "--out", str(tmp_path / "s1000"), "--samples", str(MAX_SAMPLES)])
    print(f"peak RSS: --samples 10 {small:.0f} MB, --samples {MAX_SAMPLES} {large:.0f} MB")
    assert large - small < 100, (small, large)
