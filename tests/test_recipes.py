"""Every recipe's --smoke run: end to end on a tiny synthetic scene, producing its table and plot."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
NAMES = ["table1", "ablation_fusion", "ablation_head", "baseline", "learned_weights"]


def _smoke(name, out, *extra):
    cmd = [sys.executable, str(RECIPES / f"{name}.py"), "--smoke", "--out", str(out),
           "--device", "cpu", "--no-progress", *extra]  # fmt: skip
    return cmd, subprocess.run(cmd, capture_output=True, text=True, timeout=300)


pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name", NAMES)
def test_recipe_smoke(name, tmp_path):
    out = tmp_path / name
    cmd, proc = _smoke(name, out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = (out / f"{name}.md").read_text()
    assert "smokeroom" in table and "m, " in table
    assert (out / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    runs = sorted(out.glob("runs/*/smokeroom/eval/summary.json"))
    assert len(runs) >= 2
    for path in runs:  # the protocol: the end of the schedule, reported on test
        summary = json.loads(path.read_text())
        assert summary["selected_on"] == "end of schedule"
        assert summary["checkpoint"].endswith("final.pt")
    assert "No choice was made on the test split" in table
    # Rerunning skips the finished runs.
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert again.returncode == 0 and again.stdout.count("skip ") == len(runs)


def test_table1_has_paper_columns(tmp_path):
    import runpy

    table1 = runpy.run_path(str(RECIPES / "table1.py"))["table1"]
    rows = [
        {"scene": "chess", "variant": v, "median_translation_m": 0.3, "median_rotation_deg": 12.34}
        for v in ("hourglass-pose", "hourglasssum-pose")
    ]
    md = table1(rows)
    assert "0.15m, 6.53°" in md and "0.15m, 6.17°" in md  # the paper's chess cells
    assert "2.00x, 1.89x" in md and "2.00x, 2.00x" in md  # measured / paper
    assert "| average |" in md


def _val_scores(out: Path, scene: str = "smokeroom") -> dict[float, float]:
    scores = {}
    for metrics in out.glob(f"runs/val/beta-*/{scene}/metrics.jsonl"):
        beta = float(metrics.parent.parent.name.removeprefix("beta-"))
        scores[beta] = json.loads(metrics.read_text().splitlines()[-1])["val"]["score"]
    return scores


def test_beta_grid_chooses_on_validation_only(tmp_path):
    import h5py
    import numpy as np

    out = tmp_path / "grid"
    cmd, proc = _smoke("beta_grid", out)
    assert proc.returncode == 0, proc.stderr[-3000:]
    choice = json.loads((out / "beta_choice.json").read_text())["smokeroom"]
    scores = _val_scores(out)
    assert sorted(scores) == [1.0, 5.0, 10.0]
    assert choice["beta"] == min(scores, key=scores.get)
    assert choice["validation"].startswith("last 15% of seq-01")
    table = (out / "beta_grid.md").read_text()
    assert "validation score" in table and "(chosen)" in table and "which no choice saw" in table
    chosen = json.loads(
        (
            out
            / "runs"
            / "chosen"
            / f"beta-{choice['beta']:g}"
            / "smokeroom"
            / "eval"
            / "summary.json"
        ).read_text()
    )
    assert chosen["selected_on"] == "end of schedule"
    # The same grid on data whose test poses are scrambled chooses the same beta.
    other = tmp_path / "scrambled"
    other.mkdir()
    for name in ("smoke-raw", "smoke-data"):
        shutil.copytree(out / name, other / name)
    rng = np.random.default_rng(1)
    for shard in (other / "smoke-data" / "smokeroom").glob("test-*.h5"):
        with h5py.File(shard, "r+") as f:
            f["t"][...] = rng.uniform(-9, 9, size=f["t"].shape).astype(np.float32)
    _, again = _smoke("beta_grid", other)
    assert again.returncode == 0, again.stderr[-3000:]
    assert (
        json.loads((other / "beta_choice.json").read_text())["smokeroom"]["beta"] == choice["beta"]
    )
    assert _val_scores(other) == scores
    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0 and "skip chosen/" in rerun.stdout
    assert not [line for line in rerun.stdout.splitlines() if line.startswith("train ")]


def test_recipe_errors_are_one_line(tmp_path):
    cmd, proc = _smoke("table1", tmp_path / "big", "--crop-size", "64")
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().startswith("table1: error: --crop-size 64x64 is larger")


def test_table1_smoke_on_a_cambridge_layout(tmp_path):
    out = tmp_path / "cam"
    _, proc = _smoke("table1", out, "--smoke-layout", "cambridge")
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(next(out.glob("runs/*/smokeroom/eval/summary.json")).read_text())
    assert summary["dataset"] == "cambridge" and summary["paper"] is None
    assert "smokeroom" in (out / "table1.md").read_text()
