"""Every recipe's --smoke run: end to end on a tiny synthetic scene, producing its table and plot."""

from __future__ import annotations

import contextlib
import io
import json
import os
import runpy
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import REPO, shared_folder


def test_recipe_small_images_one_line_error(tmp_path):
    proc = run_here("table1", "--out", str(tmp_path / "t"), "--image-size", "24", *SMOKE)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "larger than the prepared images" in proc.stderr
    shutil.rmtree(tmp_path / "t", ignore_errors=True)


RECIPES = REPO / "recipes"


NAMES = ["table1", "ablation_fusion", "ablation_head", "baseline", "learned_weights"]


#: Every smoke run trains the test-only tiny encoder (tests/models/tiny_encoder.py, known to
#: child processes through HGLOC_PLUGINS): a run's last.pt is ~1 MB instead of ResNet34's.
SMOKE = ("--smoke", "--device", "cpu", "--no-progress", "--encoder", "tiny-test")


def _smoke_cmd(name, out, *extra):
    """The command line of ``recipes/<name>.py --smoke`` (for the runs that need a process)."""
    return [sys.executable, str(RECIPES / f"{name}.py"), "--out", str(out), *SMOKE, *extra]


def run_here(name: str, *argv: str) -> subprocess.CompletedProcess:
    """Run ``recipes/<name>.py ARGV`` in this process, as ``python recipes/<name>.py`` would.

    Its exit status, stdout and stderr come back as a subprocess's would: the recipes'
    behaviour is tested without paying a new interpreter and torch import per run.
    """
    out, err = io.StringIO(), io.StringIO()
    saved, sys.argv = sys.argv, [f"{name}.py", *argv]
    code = 0
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            runpy.run_path(str(RECIPES / f"{name}.py"), run_name="__main__")
    except SystemExit as end:
        if isinstance(end.code, str):  # the interpreter would print it and exit 1
            err.write(end.code + "\n")
        code = end.code if isinstance(end.code, int) else (0 if end.code is None else 1)
    finally:
        sys.argv = saved
    return subprocess.CompletedProcess([name, *argv], code, out.getvalue(), err.getvalue())


def _smoke(name, out, *extra):
    """``recipes/<name>.py --smoke`` in this process: ``(rerun, result)``; ``rerun()`` runs it again."""
    argv = ("--out", str(out), *SMOKE, *extra)
    return (lambda: run_here(name, *argv)), run_here(name, *argv)


def _val_scores(out: Path, scene: str = "smokeroom") -> dict[float, float]:
    scores = {}
    for metrics in out.glob(f"runs/val/beta-*/{scene}/metrics.jsonl"):
        beta = float(metrics.parent.parent.name.removeprefix("beta-"))
        scores[beta] = json.loads(metrics.read_text().splitlines()[-1])["val"]["score"]
    return scores


#: Each recipe's variant that is the plain HourglassSum-Pose (the same TrainConfig as table1's
#: ``hourglasssum-pose``): trained once, by the shared table1 run, and seeded into the others'
#: folders as a finished run, which the recipe skips (its documented resume behaviour).
DEFAULT_VARIANT = {
    "ablation_fusion": "fusion-sum",
    "ablation_head": "head-conv",
    "baseline": "hourglasssum-pose",
    "learned_weights": "beta-default",
}


@pytest.fixture(scope="session")
def table1_smoke(tmp_path_factory):
    """``recipes/table1.py --smoke`` run once per session (across xdist workers): ``(rerun, out)``.

    Shared, read-only, by test_recipe_smoke[table1], the other recipes' smoke tests (the
    default variant's run) and the --jobs test (the one-at-a-time table).
    """

    def make(folder):
        _, proc = _smoke("table1", folder / "table1")
        assert proc.returncode == 0, proc.stderr[-3000:]

    folder = shared_folder(tmp_path_factory, "table1-smoke", make)
    return (lambda: run_here("table1", "--out", str(folder / "table1"), *SMOKE)), folder / "table1"


@pytest.mark.parametrize("name", NAMES)
def test_recipe_smoke(name, tmp_path, table1_smoke):
    if name == "table1":
        rerun, out = table1_smoke
    else:
        out = tmp_path / name
        seeded = out / "runs" / DEFAULT_VARIANT[name] / "smokeroom"
        # Hard links: the recipe only reads a finished run it skips.
        shutil.copytree(
            table1_smoke[1] / "runs" / "hourglasssum-pose" / "smokeroom",
            seeded,
            copy_function=os.link,
        )
        rerun, proc = _smoke(name, out)
        assert proc.returncode == 0, proc.stderr[-3000:]
        skipped = [line for line in proc.stdout.splitlines() if line.startswith("skip ")]
        assert skipped == [
            f"skip {DEFAULT_VARIANT[name]}/smokeroom: done ({seeded / 'eval' / 'summary.json'})"
        ]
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
    again = rerun()
    assert again.returncode == 0 and again.stdout.count("skip ") == len(runs)


def test_table1_has_paper_columns(tmp_path):
    import runpy

    table1 = runpy.run_path(str(RECIPES / "table1.py"))["table1"]
    papers = {"hourglass-pose": (0.15, 6.53), "hourglasssum-pose": (0.15, 6.17)}
    rows = [
        {
            "scene": "chess",
            "variant": v,
            "median_translation_m": 0.3,
            "median_rotation_deg": 12.34,
            "paper": {"median_translation_m": t, "median_rotation_deg": r},
        }
        for v, (t, r) in papers.items()
    ]
    md = table1(rows)
    assert "0.15m, 6.53°" in md and "0.15m, 6.17°" in md  # the paper's chess cells
    assert "2.00x, 1.89x" in md and "2.00x, 2.00x" in md  # measured / paper
    assert "| average |" in md
    # Not the paper's variant (its summaries say why): no paper cell, no ratio.
    note = "paper: not this variant (encoder weights none)"
    other = table1([{**r, "paper": None, "paper_note": note} for r in rows])
    assert "6.53°" not in other and other.count(note) == 2


def test_beta_grid_chooses_on_validation_only(tmp_path):
    import h5py
    import numpy as np

    out = tmp_path / "grid"
    rerun, proc = _smoke("beta_grid", out)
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
    again = rerun()
    assert again.returncode == 0 and "skip chosen/" in again.stdout
    assert not [line for line in again.stdout.splitlines() if line.startswith("train ")]


def test_table1_beta_grid_trains_both_models_with_the_beta_chosen_on_validation(tmp_path):
    out = tmp_path / "t1"
    _, proc = _smoke("table1", out, "--beta", "grid")
    assert proc.returncode == 0, proc.stderr[-3000:]
    scores = _val_scores(out)  # the grid, per scene, before Table 1's runs
    assert sorted(scores) == [1.0, 5.0, 10.0]
    choice = json.loads((out / "beta_choice.json").read_text())["smokeroom"]
    assert choice["beta"] == min(scores, key=scores.get)
    assert choice["validation"].startswith("last 15% of seq-01")
    for variant in ("hourglass-pose", "hourglasssum-pose"):
        run = out / "runs" / variant / "smokeroom"
        assert json.loads((run / "config.json").read_text())["beta"] == choice["beta"]
        assert json.loads((run / "eval" / "summary.json").read_text())["frames"] > 0
    table = (out / "table1.md").read_text()
    assert "| smokeroom |" in table and "No choice was made on the test split" in table


def test_recipe_errors_are_one_line(tmp_path):
    # A process: what a user's shell shows (one line, no traceback), exit 1.
    cmd = _smoke_cmd("table1", tmp_path / "big", "--crop-size", "64")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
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


def _jobs_smoke(out, *extra):
    """table1 --smoke with --jobs: the recipe here, its trainings in child processes."""
    return run_here("table1", "--out", str(out), *SMOKE, *extra)


def test_table1_launcher_local_jobs_2_runs_two_trainings_at_once_with_the_same_table(
    tmp_path, table1_smoke
):
    two = _jobs_smoke(tmp_path / "two", "--launcher", "local", "--jobs", "2")
    assert two.returncode == 0, two.stderr[-3000:]
    lines = two.stdout.splitlines()
    started = [i for i, line in enumerate(lines) if "] started (" in line]
    finished = [i for i, line in enumerate(lines) if "] finished in " in line]
    assert len(started) == 2 and len(finished) == 2
    assert max(started) < min(finished)  # both were running at once
    for variant in ("hourglass-pose", "hourglasssum-pose"):
        run = tmp_path / "two" / "runs" / variant / "smokeroom"
        log = (run / "train.log").read_text()  # each child's output in its own file
        assert "epoch 1/1" in log and f"run: {run}" in log
        assert json.loads((run / "eval" / "summary.json").read_text())["frames"] > 0
    # The same recipe one run at a time (the shared table1 --smoke run, same settings).
    # Seeded, on CPU: the same numbers, whichever way the runs were scheduled.
    one = table1_smoke[1]
    assert (tmp_path / "two" / "table1.md").read_text() == (one / "table1.md").read_text()
    again = _jobs_smoke(tmp_path / "two", "--jobs", "2")  # --jobs 2 alone: local; skipped
    assert again.returncode == 0 and again.stdout.count("skip ") == 2
    assert "started" not in again.stdout


def test_table1_seeds_2_jobs_2_prints_mean_and_std_cells(tmp_path, table1_smoke):
    out = tmp_path / "seeds"
    for variant in ("hourglass-pose", "hourglasssum-pose"):  # seed 0 is the shared run: linked
        shutil.copytree(
            table1_smoke[1] / "runs" / variant / "smokeroom",
            out / "runs" / variant / "smokeroom" / "seed-0",
            copy_function=os.link,
        )
    proc = _jobs_smoke(out, "--seeds", "2", "--jobs", "2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.count("] started (") == 2  # only seed 1 of each variant trained
    for variant in ("hourglass-pose", "hourglasssum-pose"):
        run = out / "runs" / variant / "smokeroom" / "seed-1"
        assert json.loads((run / "config.json").read_text())["seed"] == 1
    table = (out / "table1.md").read_text()
    row = next(line for line in table.splitlines() if line.startswith("| smokeroom |"))
    assert row.count(" ± ") == 4  # t and r of both variants: mean ± std over the seeds
    assert "| average |" in table and "mean ± std over N = 2 seeds (0, 1)" in table
    # The default beta came from the training poses, recorded as such.
    saved = json.loads(
        (table1_smoke[1] / "runs" / "hourglasssum-pose" / "smokeroom" / "config.json").read_text()
    )
    assert saved["beta_source"] == "training poses" and "beta_note" not in saved
