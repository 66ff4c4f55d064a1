"""The launcher choice and its options; serial and local launches with the training replaced."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from hgloc.core.errors import HglocError
from hgloc.experiments import launch as launch_module
from hgloc.experiments import runs as runs_module
from hgloc.experiments.launch import LaunchOptions, launch, launch_train, launcher_name
from hgloc.experiments.runs import Run, RunsPending
from hgloc.training.config import TrainConfig


def test_launcher_name_jobs_above_one_means_local():
    assert launcher_name(LaunchOptions()) == "serial"
    assert launcher_name(SimpleNamespace(launcher="serial", jobs=3)) == "local"
    assert launcher_name(SimpleNamespace(launcher="slurm", jobs=3)) == "slurm"
    assert launcher_name(SimpleNamespace()) == "serial"  # hgloc train's options: no jobs


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("slurm_gpus_per_run", 0, "--slurm-gpus-per-run must be at least 1"),
        ("slurm_time", -5, "--slurm-time must be at least 1"),
        ("slurm_array_parallelism", True, "--slurm-array-parallelism must be at least 1"),
        ("slurm_mem", 0.0, "--slurm-mem must be a positive number of GB"),
        ("slurm_extra", ("mail-type",), "expected KEY=VALUE"),
    ],
)
def test_launch_options_refuse_bad_values(field, value, message):
    with pytest.raises(ValueError, match=message):
        LaunchOptions(**{field: value})


def _runs(tmp_path, n=2, evaluate=True):
    return [
        Run(
            f"v{k}/s",
            TrainConfig(data=str(tmp_path), scene="s", out=str(tmp_path / f"r{k}"), device="cpu"),
            evaluate=evaluate,
        )
        for k in range(n)
    ]


def test_serial_trains_then_evaluates_each_run_in_order(tmp_path, monkeypatch):
    done = []
    monkeypatch.setattr(runs_module, "train", lambda c: done.append(("train", c.out)) or c.out)
    monkeypatch.setattr(
        runs_module, "evaluate", lambda c: done.append(("eval", str(c.out.parent))) or {"n": "s"}
    )
    runs = _runs(tmp_path)
    got = launch(LaunchOptions(), runs, tmp_path, "r")
    assert got == {r.folder: {"n": "s"} for r in runs}
    assert done == [
        ("train", str(tmp_path / "r0")),
        ("eval", str(tmp_path / "r0")),
        ("train", str(tmp_path / "r1")),
        ("eval", str(tmp_path / "r1")),
    ]
    assert launch(LaunchOptions(), [], tmp_path, "r") == {}


def test_local_gives_the_runs_to_the_job_pool_and_evaluates_as_each_ends(tmp_path, monkeypatch):
    seen = {}

    def train_jobs(runs, max_jobs, gpus, on_done):
        seen.update(runs=runs, max_jobs=max_jobs, gpus=gpus)
        for run in runs:
            on_done(run)

    monkeypatch.setattr(launch_module, "train_jobs", train_jobs)
    monkeypatch.setattr(launch_module, "evaluate_one", lambda run: {"of": run.name})
    runs = _runs(tmp_path)
    got = launch(SimpleNamespace(launcher="local", jobs=3, gpus="0,1"), runs, tmp_path, "r")
    assert got == {r.folder: {"of": r.name} for r in runs}
    assert seen == {"runs": runs, "max_jobs": 3, "gpus": []}  # CPU runs: no GPU given


def test_launch_train_prints_what_a_pending_launch_says(tmp_path, monkeypatch, capsys):
    def pending(options, runs, out, recipe):
        assert [r.folder for r in runs] == [tmp_path / "r0"] and not runs[0].evaluate
        assert (out, recipe) == (tmp_path / "r0", "train")
        raise RunsPending("submitted job 7")

    monkeypatch.setattr(launch_module, "launch", pending)
    config = _runs(tmp_path, 1)[0].train
    assert launch_train(config, LaunchOptions(launcher="slurm")) == 0
    assert capsys.readouterr().out == "submitted job 7\n"


@pytest.fixture
def registry():
    """The launcher registry, restored after the test."""
    saved = dict(launch_module.LAUNCHERS)
    yield launch_module.LAUNCHERS
    launch_module.LAUNCHERS.clear()
    launch_module.LAUNCHERS.update(saved)


def test_a_registered_launcher_is_a_choice_and_launch_calls_it(registry, tmp_path):
    from hgloc.experiments.recipe import RecipeConfig, recipe_parser

    assert list(registry) == ["serial", "local", "slurm"]  # the built-in ones, in this order
    seen = []

    def mine(options, runs, out, recipe):
        seen.append((options.launcher, [r.name for r in runs], out, recipe))
        return {r.folder: {"by": "mine"} for r in runs}

    assert launch_module.register_launcher("mine", mine) is mine
    runs = _runs(tmp_path, n=1)
    options = RecipeConfig(out=tmp_path, launcher="mine")
    assert launch(options, runs, tmp_path, "r") == {runs[0].folder: {"by": "mine"}}
    assert seen == [("mine", ["v0/s"], tmp_path, "r")]
    args = recipe_parser("a recipe").parse_args(["--out", str(tmp_path), "--launcher", "mine"])
    assert args.launcher == "mine"  # a --launcher choice as soon as it is registered


def test_register_launcher_refuses_what_would_shadow_or_break(registry):
    register = launch_module.register_launcher
    with pytest.raises(ValueError, match="registered already"):
        register("serial", lambda *a: {})
    with pytest.raises(ValueError, match="lowercase letters"):
        register("My Launcher", lambda *a: {})
    with pytest.raises(ValueError, match="is not callable"):
        register("mine", "not a function")
    replaced = register("serial", lambda *a: {"x": 1}, replace=True)
    assert launch(LaunchOptions(), [], Path("."), "r") == replaced()


def test_an_unregistered_launcher_is_a_named_error(tmp_path):
    with pytest.raises(HglocError, match=r"--launcher gone: not a registered launcher; choose"):
        launch(SimpleNamespace(launcher="gone"), [], tmp_path, "r")
