"""The Slurm launcher's pieces without a cluster: sbatch settings and script, the folder
check of --collect, the states read from a fake sacct/squeue (tests/fake_slurm)."""

from __future__ import annotations

import json
import os
from types import SimpleNamespace

import pytest

from hgloc.core.errors import HglocError
from hgloc.experiments.launch import LaunchOptions
from hgloc.experiments.slurm import (
    _all_states,
    check_recipe_folder,
    sbatch_parameters,
    sbatch_script,
)
from tests.helpers import REPO

pytest.importorskip("submitit")


def test_sbatch_parameters_follow_the_flags():
    options = LaunchOptions(
        slurm_partition="a100",
        slurm_time=90,
        slurm_gpus_per_run=4,
        slurm_cpus_per_gpu=6,
        slurm_mem=80,
        slurm_qos="high",
        slurm_array_parallelism=8,
        slurm_extra=("mail-type=END",),
    )
    params = sbatch_parameters(options, 20, "hgloc-table1")
    assert params == {
        "job_name": "hgloc-table1",
        "partition": "a100",
        "time": 90,
        "nodes": 1,
        "ntasks_per_node": 4,
        "gpus_per_node": 4,
        "cpus_per_task": 6,
        "qos": "high",
        "signal_delay_s": 120,
        "array_parallelism": 8,
        "additional_parameters": {"mail-type": "END"},
        "mem_gb": 80,
    }
    assert sbatch_parameters(LaunchOptions(), 3, "j")["array_parallelism"] == 3


def test_sbatch_script_of_an_array_and_of_one_job(tmp_path):
    params = sbatch_parameters(LaunchOptions(slurm_partition="gpu", slurm_mem=64), 14, "j")
    script = sbatch_script(params, tmp_path, 14)
    for line in (
        "--array=0-13%14",
        "--partition=gpu",
        "--mem=64GB",
        "--signal=USR2@120",
        f"--output={tmp_path}/%A_%a_0_log.out",
        f"--error={tmp_path}/%A_%a_0_log.err",
    ):
        assert f"#SBATCH {line}\n" in script
    assert "-m submitit.core._submit" in script
    one = sbatch_script(sbatch_parameters(LaunchOptions(), 1, "j"), tmp_path, 1)
    assert "--array" not in one and f"--output={tmp_path}/%j_0_log.out" in one


def test_collect_accepts_only_a_folder_of_the_recipe(tmp_path):
    with pytest.raises(HglocError, match="is not the output folder of recipe 'table1'"):
        check_recipe_folder(tmp_path, "table1")
    (tmp_path / "slurm").mkdir()
    (tmp_path / "slurm" / "jobs.json").write_text(json.dumps({"recipe": "beta_grid"}))
    with pytest.raises(HglocError, match="holds the runs of recipe 'beta_grid', not 'table1'"):
        check_recipe_folder(tmp_path, "table1")
    check_recipe_folder(tmp_path, "beta_grid")
    (tmp_path / "slurm" / "jobs.json").write_text("{not json")
    with pytest.raises(HglocError, match="not a jobs record"):
        check_recipe_folder(tmp_path, "beta_grid")
    other = tmp_path / "serial"
    other.mkdir()
    (other / "table1.md").write_text("# Table 1\n")  # a table written by another launcher
    check_recipe_folder(other, "table1")


def test_states_from_sacct_then_squeue(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", f"{REPO / 'tests' / 'fake_slurm'}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setenv("FAKE_SLURM_DIR", str(tmp_path))
    state = tmp_path / "state"
    state.mkdir()
    for key, value in {"1000_0": "COMPLETED", "1000_1": "RUNNING", "1000_2": "FAILED"}.items():
        (state / key).write_text(value)
    got = _all_states(["1000_0", "1000_1", "1000_2", "1000_9"])
    assert got == {"1000_0": "COMPLETED", "1000_1": "RUNNING", "1000_2": "FAILED"}
    assert _all_states([]) == {}


def test_a_queued_or_running_run_is_not_submitted_again_a_failed_one_is(tmp_path, monkeypatch):
    from hgloc.experiments import slurm
    from hgloc.experiments.runs import Run
    from hgloc.experiments.slurm import launch_slurm
    from hgloc.training.config import TrainConfig

    runs = [
        Run(n, TrainConfig(data=str(tmp_path), scene="s", out=str(tmp_path / n)))
        for n in ("queued", "failed", "new")
    ]
    (tmp_path / "slurm").mkdir()
    record = {
        "recipe": "r",
        "arrays": [],
        "runs": {
            str(tmp_path / "queued"): {"name": "queued", "job_id": "7_0"},
            str(tmp_path / "failed"): {"name": "failed", "job_id": "7_1"},
        },
    }
    (tmp_path / "slurm" / "jobs.json").write_text(json.dumps(record))
    monkeypatch.setattr(slurm, "_all_states", lambda ids: {"7_0": "PENDING", "7_1": "FAILED"})
    submitted = []

    def submit(options, todo, folder, record, params):
        submitted.append([r.name for r in todo])
        return ["8_0", "8_1"]

    monkeypatch.setattr(slurm, "_submit", submit)
    with pytest.raises(slurm.RunsPending, match="submitted job array 8 \\(2 task\\(s\\)\\)"):
        launch_slurm(LaunchOptions(launcher="slurm"), runs, tmp_path, "r")
    assert submitted == [["failed", "new"]]
    collect = SimpleNamespace(collect=True)
    with pytest.raises(slurm.RunsPending) as info:
        launch_slurm(collect, runs, tmp_path, "r")
    assert info.value.failed and info.value.exit_code == 1
    assert "  queued: pending (job 7_0)" in str(info.value)
    assert f"  failed: failed: FAILED (job 7_1; log {tmp_path / 'slurm' / '7_1_0_log.err'})" in str(
        info.value
    )
    assert "  new: not submitted" in str(info.value)
