"""Recipes with --jobs: concurrent trainings as child processes, the same table as one at a time."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from hgloc.core.errors import HglocError, Preempted
from hgloc.experiments.jobs import Job, run_jobs, visible_gpus


def _py(code: str) -> list[str]:
    return [sys.executable, "-c", code]


PARENT = r"""
import sys
from pathlib import Path
from hgloc.core.errors import Preempted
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
        run_jobs(
            [
                Job("bad", _py("import sys; print('boom'); sys.exit(3)"), tmp_path / "b.log"),
                Job("late", _py("pass"), tmp_path / "l.log"),
            ],
            1,
            [],
            say=quiet,
        )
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
