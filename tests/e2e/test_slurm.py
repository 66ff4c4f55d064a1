"""The launchers on a cluster without one: submitit's LocalExecutor, and a fake Slurm on PATH.

Every training is the recipes' --smoke one (tests/e2e/test_recipes.py), on the shared
table1 --smoke run's data; its table is the reference (seeded, on CPU: the same numbers
whichever launcher trained the runs).
"""

from __future__ import annotations

import dataclasses
import json
import os
import runpy
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from hgloc.experiments.recipe import RecipeConfig, recipe_run
from hgloc.experiments.variants import Variant, seed_runs
from tests.e2e import test_recipes
from tests.helpers import REPO, assert_same_weights

submitit = pytest.importorskip("submitit")

RECIPES = test_recipes.RECIPES
table1_smoke = test_recipes.table1_smoke  # the shared table1 --smoke run (a fixture)
FAKE_SLURM = REPO / "tests" / "fake_slurm"
VARIANTS = [
    Variant("hourglass-pose", "hourglass-pose"),
    Variant("hourglasssum-pose", "hourglasssum-pose"),
]


def _smoke_out(out: Path, shared: Path) -> Path:
    """``out`` holding the shared run's synthetic scene (rendered once), no run."""
    for name in ("smoke-raw", "smoke-data"):
        shutil.copytree(shared / name, out / name)
    return out


def _same_threads(monkeypatch) -> None:
    # Children with this process's thread count: CPU results then match to the bit.
    monkeypatch.setenv("OMP_NUM_THREADS", str(torch.get_num_threads()))


def _wait_for(path: Path, job, timeout: float = 240) -> None:
    deadline = time.time() + timeout
    while not (path.exists() and path.read_text().strip()):
        assert job.state not in ("FINISHED", "INTERRUPTED"), job.stderr()
        assert time.time() < deadline, f"no {path} after {timeout} s"
        time.sleep(0.05)


def test_two_variant_table_through_submitits_local_executor(tmp_path, table1_smoke, monkeypatch):
    from hgloc.experiments.slurm_task import RunTask

    _same_threads(monkeypatch)
    out = _smoke_out(tmp_path / "t1", table1_smoke[1])
    config = RecipeConfig(out=out, smoke=True, device="cpu", progress="off", encoder="tiny-test")
    runs = [
        recipe_run(config, out / "smoke-data", s, v, f)
        for v, s, f, _ in seed_runs(config, VARIANTS, ["smokeroom"])
    ]
    executor = submitit.LocalExecutor(folder=out / "slurm")
    executor.update_parameters(timeout_min=10)
    jobs = executor.submit_array([RunTask(r) for r in runs])  # pickled, run in subprocesses
    summaries = [job.result() for job in jobs]
    assert [s["model"] for s in summaries] == ["hourglass-pose", "hourglasssum-pose"]
    # The recipe then finds every run finished and builds its table: the same numbers.
    monkeypatch.setattr(sys, "argv", ["table1.py", "--out", str(out), *test_recipes.SMOKE])
    runpy.run_path(str(RECIPES / "table1.py"), run_name="__main__")
    assert (out / "table1.md").read_text() == (table1_smoke[1] / "table1.md").read_text()


def test_a_task_at_its_time_limit_is_requeued_and_ends_as_an_uninterrupted_run(
    tmp_path, table1_smoke, monkeypatch
):
    from hgloc.experiments.slurm_task import TASK_FILE, RunTask
    from hgloc.training.train import train

    _same_threads(monkeypatch)
    out = _smoke_out(tmp_path / "rq", table1_smoke[1])
    config = RecipeConfig(
        # ResNet34 (the default encoder), not the tiny one: its epochs take long enough that
        # the signal after the first one reliably meets a running training (the tiny
        # encoder's 5 epochs can end before the signal arrives).
        out=out,
        smoke=True,
        device="cpu",
        progress="off",
        epochs=5,
    )
    run = recipe_run(
        config,
        out / "smoke-data",
        "smokeroom",
        VARIANTS[1],
        out / "runs" / "hourglasssum-pose" / "smokeroom",
    )
    executor = submitit.LocalExecutor(folder=out / "slurm", max_num_timeout=2)
    executor.update_parameters(timeout_min=5, signal_delay_s=60)
    job = executor.submit(RunTask(run))
    _wait_for(run.folder / "metrics.jsonl", job)  # the first epoch is done
    pid = json.loads((run.folder / TASK_FILE).read_text())["pid"]
    # USR2 is what Slurm (and the LocalExecutor's timer) sends signal_delay_s before the
    # time limit: submitit's handler checkpoints the task, which stops the training.
    os.kill(pid, signal.SIGUSR2)
    summary = job.result()
    assert summary["checkpoint_epoch"] == 5
    log, err = job.stdout(), job.stderr()
    assert "requeued: attempt 2 resumes from last.pt" in log and "Requeued job" in log
    assert "SIGTERM: stopping training after the current step" in err
    assert "did not stop" not in log  # it stopped at once, writing last.pt
    assert "--resume" in log.split("attempt 2:")[1].splitlines()[0]
    assert json.loads((run.folder / TASK_FILE).read_text())["attempt"] == 2
    epochs = [json.loads(line)["epoch"] for line in (run.folder / "metrics.jsonl").open()]
    assert epochs == list(range(1, 6))
    straight = train(dataclasses.replace(run.train, out=str(tmp_path / "ref")))
    assert_same_weights(straight / "final.pt", run.folder / "final.pt")


def _fake_env(tmp_path: Path) -> dict:
    return {
        **os.environ,
        "PATH": f"{FAKE_SLURM}{os.pathsep}{os.environ['PATH']}",
        "FAKE_SLURM_DIR": str(tmp_path / "slurm-state"),
        "FAKE_SLURM_PYTHON": sys.executable,
        "OMP_NUM_THREADS": str(torch.get_num_threads()),
    }


def _table1(out: Path, env: dict, *extra: str) -> subprocess.CompletedProcess:
    cmd = [
        sys.executable,
        str(RECIPES / "table1.py"),
        "--out",
        str(out),
        *test_recipes.SMOKE,
        "--launcher",
        "slurm",
        "--slurm-partition",
        "gpu",
        "--slurm-time",
        "30",
        *extra,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)


def _calls(env: dict, cmd: str) -> list[list[str]]:
    path = Path(env["FAKE_SLURM_DIR"]) / "calls.jsonl"
    calls = [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []
    return [c["argv"] for c in calls if c["cmd"] == cmd]


def test_table1_on_a_fake_slurm_submit_collect_and_resubmit_nothing(tmp_path, table1_smoke):
    env = _fake_env(tmp_path)
    out = _smoke_out(tmp_path / "t1", table1_smoke[1])
    sub = _table1(out, env)
    assert sub.returncode == 0, sub.stderr[-3000:]
    assert "submitted job array 1000 (2 task(s))" in sub.stdout and "--collect" in sub.stdout
    (sbatch,) = _calls(env, "sbatch")
    script = Path(sbatch[-1]).read_text()
    for line in (
        "--partition=gpu",
        "--gpus-per-node=1",
        "--ntasks-per-node=1",
        "--array=0-1%2",
        "--time=30",
        f"--output={out}/slurm/%A_%a_0_log.out",
    ):
        assert f"#SBATCH {line}" in script
    record = json.loads((out / "slurm" / "jobs.json").read_text())
    assert record["recipe"] == "table1"
    assert sorted(r["job_id"] for r in record["runs"].values()) == ["1000_0", "1000_1"]
    deadline = time.time() + 240  # the fake runner trains the two tasks one after the other
    state = Path(env["FAKE_SLURM_DIR"]) / "state"
    while sorted(p.read_text() for p in state.glob("1000_?")) != ["COMPLETED"] * 2:
        assert time.time() < deadline, sorted((out / "slurm").glob("*_log.err"))
        time.sleep(0.2)
    for k, variant in enumerate(("hourglass-pose", "hourglasssum-pose")):  # Slurm's ids, seen
        task = json.loads((out / "runs" / variant / "smokeroom" / "slurm-task.json").read_text())
        assert task["job_id"] == f"1000_{k}" and task["tasks"] == 1
    got = _table1(out, env, "--collect")
    assert got.returncode == 0, got.stderr[-3000:]
    assert (out / "table1.md").read_text() == (table1_smoke[1] / "table1.md").read_text()
    again = _table1(out, env)  # everything finished: nothing is submitted again
    assert again.returncode == 0 and again.stdout.count("skip ") == 2
    assert len(_calls(env, "sbatch")) == 1


def _recipe(monkeypatch, capsys, *argv: str) -> tuple[int, str, str]:
    """Run recipes/table1.py in this process; return its exit status, stdout and stderr."""
    monkeypatch.setattr(sys, "argv", ["table1.py", *argv])
    try:
        runpy.run_path(str(RECIPES / "table1.py"), run_name="__main__")
        code = 0
    except SystemExit as end:
        code = end.code if isinstance(end.code, int) else 1
    got = capsys.readouterr()
    return code, got.out, got.err


SEVEN = "chess,fire,heads,office,pumpkin,redkitchen,stairs"


@pytest.mark.parametrize("seeds", [1, 3])
def test_table1_dry_run_prints_the_array_and_submits_nothing(tmp_path, monkeypatch, capsys, seeds):
    monkeypatch.setenv("PATH", f"{FAKE_SLURM}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setenv("FAKE_SLURM_DIR", str(tmp_path / "state"))
    out = tmp_path / "t1"
    code, text, err = _recipe(
        monkeypatch,
        capsys,
        "--out",
        str(out),
        "--data",
        str(tmp_path),
        "--scenes",
        SEVEN,
        "--launcher",
        "slurm",
        "--dry-run",
        "--slurm-partition",
        "a100",
        "--slurm-gpus-per-run",
        "2",
        "--slurm-mem",
        "64",
        "--slurm-extra",
        "mail-type=END",
        "--seeds",
        str(seeds),
    )
    assert code == 0, err
    n = 14 * seeds
    assert f"#SBATCH --array=0-{n - 1}%{n}" in text
    for line in (
        "--partition=a100",
        "--gpus-per-node=2",
        "--ntasks-per-node=2",
        "--mem=64GB",
        "--mail-type=END",
        "--signal=USR2@120",
        "--time=1440",
    ):
        assert f"#SBATCH {line}" in text
    rows = [line.split() for line in text.splitlines() if line.startswith("  ")]
    assert [int(r[0]) for r in rows] == list(range(n)) and len({r[1] for r in rows}) == n
    assert not out.exists() and not (tmp_path / "state").exists()  # nothing written or submitted


def test_slurm_bad_input_is_a_named_error_and_submits_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("PATH", f"{FAKE_SLURM}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setenv("FAKE_SLURM_DIR", str(tmp_path / "state"))
    base = [
        "--out",
        str(tmp_path / "t1"),
        "--data",
        str(tmp_path),
        "--scenes",
        "chess",
        "--launcher",
        "slurm",
    ]
    code, _, err = _recipe(monkeypatch, capsys, *base, "--slurm-gpus-per-run", "0")
    assert code == 2 and "--slurm-gpus-per-run must be at least 1" in err
    code, _, err = _recipe(monkeypatch, capsys, *base, "--slurm-partition", "nope")
    assert code == 1 and "sbatch refused the job array" in err and "invalid partition" in err
    assert "nothing was submitted" in err
    assert not list((tmp_path / "t1").rglob("*.pkl")) and not list(tmp_path.rglob("jobs.json"))
    foreign = tmp_path / "elsewhere"
    (foreign / "runs").mkdir(parents=True)
    code, text, err = _recipe(
        monkeypatch,
        capsys,
        "--out",
        str(foreign),
        "--data",
        str(tmp_path),
        "--scenes",
        "chess",
        "--collect",
    )
    assert code == 1 and "is not the output folder of recipe 'table1'" in err
    assert sorted(p.name for p in foreign.iterdir()) == ["runs"]  # nothing written there
    monkeypatch.setitem(sys.modules, "submitit", None)  # as if not installed
    code, _, err = _recipe(monkeypatch, capsys, *base)
    assert code == 1 and "pip install 'hgloc[cluster]'" in err
    assert len(_calls({"FAKE_SLURM_DIR": str(tmp_path / "state")}, "sbatch")) == 1  # the refused


def test_hgloc_train_launcher_slurm_submits_one_ddp_job_and_waits(
    tmp_path, tiny_data, monkeypatch, capsys
):
    from hgloc.cli.main import main
    from tests.helpers import train_cli

    for key, value in _fake_env(tmp_path).items():
        monkeypatch.setenv(key, value)
    monkeypatch.setenv("HGLOC_SLURM_POLL_S", "0.5")
    data, scene = tiny_data
    run = tmp_path / "run"
    argv = [
        *train_cli(data, scene, run, "--epochs", "1", "--device", "cpu"),
        "--launcher",
        "slurm",
        "--slurm-partition",
        "gpu",
        "--slurm-time",
        "20",
    ]
    assert main([*argv, "--slurm-gpus-per-run", "0"]) == 2  # a usage error
    assert main([*argv, "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "#SBATCH --partition=gpu" in text and "--array" not in text and not run.exists()
    # Two tasks of one job: the two ranks of hgloc's DDP (gloo on CPU), rendezvous from Slurm's
    # environment (SLURM_PROCID, SLURM_NTASKS, SLURM_JOB_NODELIST).
    assert main([*argv, "--slurm-gpus-per-run", "2", "--wait"]) == 0
    assert f"run: {run}" in capsys.readouterr().out and (run / "final.pt").exists()
    assert json.loads((run / "config.json").read_text())["world_size"] == 2
    (sbatch,) = _calls(dict(os.environ), "sbatch")
    script = Path(sbatch[-1]).read_text()
    assert "#SBATCH --time=20" in script and "#SBATCH --array" not in script
    assert "#SBATCH --ntasks-per-node=2" in script and "#SBATCH --gpus-per-node=2" in script
    assert json.loads((run / "slurm" / "jobs.json").read_text())["recipe"] == "train"


def test_a_failed_task_is_not_requeued_and_is_reported_with_its_log(tmp_path, monkeypatch, capsys):
    from hgloc.cli.main import main
    from tests.helpers import train_cli

    for key, value in _fake_env(tmp_path).items():
        monkeypatch.setenv(key, value)
    monkeypatch.setenv("HGLOC_SLURM_POLL_S", "0.5")
    run = tmp_path / "run"
    argv = [
        *train_cli(tmp_path / "no-data", "chess", run, "--device", "cpu"),
        "--launcher",
        "slurm",
        "--wait",
    ]
    assert main(argv) == 1
    err = capsys.readouterr().err
    log = run / "slurm" / "1000_0_log.err"
    assert "1 run(s) did not finish:\n  run: failed: " in err and f"(job 1000; log {log})" in err
    assert "DataError" in err and "DataError" in log.read_text()  # the task's error, its log
    assert _calls(dict(os.environ), "scontrol") == []  # not requeued
