"""Recipes with --jobs: concurrent trainings as child processes, the same table as one at a time."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hgloc.errors import HglocError, Preempted
from hgloc.experiments.jobs import Job, run_jobs, visible_gpus
from hgloc.training.command import resume_command, train_argv
from hgloc.training.config import TrainConfig

RECIPES = Path(__file__).resolve().parents[1] / "recipes"


def _smoke(out, *extra):
    cmd = [sys.executable, str(RECIPES / "table1.py"), "--smoke", "--out", str(out), "--device",
           "cpu", "--no-progress", *extra]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=900)


def test_table1_jobs_2_runs_two_trainings_at_once_with_the_same_table(tmp_path):
    two = _smoke(tmp_path / "two", "--jobs", "2")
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
    one = _smoke(tmp_path / "one")
    assert one.returncode == 0, one.stderr[-3000:]
    # Seeded, on CPU: the same numbers, whichever way the runs were scheduled.
    assert (tmp_path / "two" / "table1.md").read_text() == (
        tmp_path / "one" / "table1.md"
    ).read_text()
    again = _smoke(tmp_path / "two", "--jobs", "2")  # finished runs are skipped
    assert again.returncode == 0 and again.stdout.count("skip ") == 2
    assert "started" not in again.stdout


def test_train_argv_rebuilds_the_configuration():
    config = TrainConfig(
        data="d", scene="chess", out="runs/a b", model="hourglass-pose", epochs=7,
        milestones=(3, 5), lr=3e-4, batch_size=8, beta=2.5, loss="learned", encoder_weights=None,
        crop_size=(32, 48), jitter=0.2, device="cpu", precision="tf32", workers=0, in_memory=True,
        seed=4, val="auto", monitor_test=True, eval_every=0, save_every_min=float("inf"),
        save_every=3, compile=True, progress=False,
        model_options={"head": "spp", "hidden": 64, "spp_levels": [1, 2], "dropout": 0.1},
    )  # fmt: skip
    argv = train_argv(config)
    assert argv[argv.index("--crop-size") + 1] == "32x48"
    assert "--no-progress" in argv and "--in-memory" in argv and "--resume" not in argv
    from hgloc.cli.main import _parser
    from hgloc.models.options import ModelOverrides
    from hgloc.options import from_args

    args = _parser().parse_args(["train", *argv])
    back = from_args(TrainConfig, args, model_options=from_args(ModelOverrides, args).as_options())
    assert back.encoder_weights == "none"
    assert dataclasses.replace(back, encoder_weights=None, model_options={}) == dataclasses.replace(
        config, model_options={}
    )
    assert back.model_options == {"head": "spp", "hidden": 64, "spp_levels": (1, 2), "dropout": 0.1}
    assert train_argv(TrainConfig(data="d", scene="s", out="o")) == [
        "--data",
        "d",
        "--scene",
        "s",
        "--out",
        "o",
    ]
    cmd = resume_command(dataclasses.replace(config, overwrite=False))
    assert cmd.startswith("hgloc train --data d --scene chess --out 'runs/a b' ") and cmd.endswith(
        "--resume --no-progress --head spp --spp-levels 1,2 --hidden 64 --dropout 0.1"
    )
    assert resume_command(config, world=4).startswith("torchrun --nproc-per-node 4 -m hgloc train ")
    with pytest.raises(ValueError, match="no 'hgloc train' flag"):
        train_argv(dataclasses.replace(config, model_options={"widths": 3}))


def _py(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def test_run_jobs_gives_each_child_a_gpu_and_its_own_log(tmp_path):
    show = "import os; print('gpu', os.environ.get('CUDA_VISIBLE_DEVICES'))"
    jobs = [Job(f"j{i}", _py(show), tmp_path / f"j{i}" / "train.log") for i in range(3)]
    done, lines = [], []
    jobs[0].on_done = lambda: done.append("j0")
    run_jobs(jobs, 3, ["0", "1"], say=lines.append)
    gpus = [(tmp_path / f"j{i}" / "train.log").read_text().split()[-1] for i in range(3)]
    assert gpus == ["0", "1", "0"]  # round-robin; the third shares a GPU
    assert done == ["j0"]
    assert all(line.startswith("[j") for line in lines)
    run_jobs([Job("cpu", _py(show), tmp_path / "cpu.log")], 1, [], say=lines.append)
    assert (tmp_path / "cpu.log").read_text().split()[-1] == os.environ.get(
        "CUDA_VISIBLE_DEVICES", "None"
    )


def test_run_jobs_reports_failures_and_preemption(tmp_path):
    quiet = [].append
    with pytest.raises(HglocError, match="first bad") as exc:
        run_jobs([Job("bad", _py("import sys; print('boom'); sys.exit(3)"), tmp_path / "b.log"),
                  Job("late", _py("pass"), tmp_path / "l.log")], 1, [], say=quiet)  # fmt: skip
    assert exc.value.exit_code == 3 and "1 not started" in str(exc.value)
    assert not (tmp_path / "l.log").exists()
    with pytest.raises(Preempted, match="stopped trainings .*: term"):
        run_jobs(
            [Job("term", _py("import sys; sys.exit(75)"), tmp_path / "t.log")], 1, [], say=quiet
        )


def test_visible_gpus(monkeypatch):
    assert visible_gpus("0, 2") == ["0", "2"]
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "3,5")
    assert visible_gpus() == ["3", "5"]
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "")
    assert visible_gpus() == []


PARENT = r"""
import sys
from pathlib import Path
from hgloc.errors import Preempted
from hgloc.experiments.jobs import Job, run_jobs

folder = Path(sys.argv[1])
child = (
    "import signal, sys, time\n"
    "from pathlib import Path\n"
    "def stop(*a):\n"
    "    print('child got SIGTERM', flush=True)\n"
    "    sys.exit(75)\n"
    "signal.signal(signal.SIGTERM, stop)\n"
    f"Path({str(folder)!r}, 'child-up').touch()\n"
    "time.sleep(120)\n"
)
try:
    run_jobs([Job("sleepy", [sys.executable, "-c", child], folder / "child.log")], 1, [])
except Preempted as err:
    print("parent:", err, flush=True)
    sys.exit(err.exit_code)
"""


def test_a_signal_to_the_parent_reaches_each_child_once(tmp_path):
    proc = subprocess.Popen(_py(PARENT) + [str(tmp_path)], stdout=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not (tmp_path / "child-up").exists():
        assert proc.poll() is None and time.time() < deadline
        time.sleep(0.05)
    proc.send_signal(
        signal.SIGINT
    )  # Ctrl-C: the child is in its own session, the parent passes it on
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 75
    assert "stopped trainings (last.pt written): sleepy" in out
    assert (tmp_path / "child.log").read_text().count("child got SIGTERM") == 1


ORPHAN = r"""
import sys, time
from pathlib import Path
from hgloc.training.signals import StopSignals

folder = Path(sys.argv[1])
with StopSignals() as stop:
    (folder / "child-up").touch()
    deadline = time.time() + 120
    while not stop.requested and time.time() < deadline:
        time.sleep(0.05)
    (folder / "child-stopped").write_text(stop.name)
"""


def test_a_child_is_stopped_when_its_recipe_dies(tmp_path):
    script = tmp_path / "orphan.py"
    script.write_text(ORPHAN)
    parent = (
        "import sys\n"
        "from pathlib import Path\n"
        "from hgloc.experiments.jobs import Job, run_jobs\n"
        f"run_jobs([Job('orphan', [sys.executable, {str(script)!r}, {str(tmp_path)!r}],"
        f" Path({str(tmp_path)!r}, 'orphan.log'))], 1, [])\n"
    )
    proc = subprocess.Popen(_py(parent))
    deadline = time.time() + 120
    while not (tmp_path / "child-up").exists():
        assert proc.poll() is None and time.time() < deadline
        time.sleep(0.05)
    proc.kill()  # SIGKILL: the parent can pass nothing on
    proc.wait()
    while not (tmp_path / "child-stopped").exists():
        assert time.time() < deadline, (tmp_path / "orphan.log").read_text()
        time.sleep(0.05)
    assert (tmp_path / "child-stopped").read_text() == "SIGTERM"
