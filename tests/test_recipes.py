"""Every recipe's --smoke run: end to end on a tiny synthetic scene, producing its table and plot."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

RECIPES = Path(__file__).resolve().parents[1] / "recipes"
NAMES = ["table1", "ablation_fusion", "ablation_head", "beta_grid", "baseline", "learned_weights"]


@pytest.mark.parametrize("name", NAMES)
def test_recipe_smoke(name, tmp_path):
    out = tmp_path / name
    cmd = [
        sys.executable,
        str(RECIPES / f"{name}.py"),
        "--smoke",
        "--out",
        str(out),
        "--device",
        "cpu",
        "--no-progress",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    table = (out / f"{name}.md").read_text()
    assert "smokeroom" in table and "m, " in table
    assert (out / f"{name}.png").read_bytes()[:4] == b"\x89PNG"
    runs = sorted(p.parent.name for p in out.glob("runs/*/smokeroom/eval/summary.json"))
    assert len(runs) >= 2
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
