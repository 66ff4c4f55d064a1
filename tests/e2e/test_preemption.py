"""The checkpoint policy and preemption: last.pt by time, kill/SIGTERM + --resume == a straight run.

Training subprocesses run ``tests``' child script below, which patches hgloc in that
process only: to pause at a given training step (the test then signals it), to hang at an
epoch (the test then kills it), or to make the write of last.pt stop half-way.
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

import hgloc.checkpoint as checkpoint_module
from hgloc.checkpoint import load_checkpoint, model_from_checkpoint
from hgloc.cli.main import main
from hgloc.training.config import TrainConfig
from hgloc.training.train import train
from tests import helpers
from tests.helpers import CheckpointWrites, tiny_config, train_cli

CHILD = r"""
import io, os, sys, time
from pathlib import Path

marks, modes, argv = Path(sys.argv[1]), sys.argv[2].split(","), sys.argv[3:]
import torch
import hgloc.checkpoint as C
import hgloc.training.loop as L
import hgloc.training.train as T
from hgloc.cli.main import main

def wait_for(name):
    (marks / f"at-{name}").write_text(str(os.getpid()))
    deadline = time.time() + 300
    while not (marks / f"go-{name}").exists():
        if time.time() > deadline:
            sys.exit(99)
        time.sleep(0.02)

rank = os.environ.get("RANK", "0")
for mode in modes:
    name, _, arg = mode.partition("=")
    if name == "stop-check-every":  # under torchrun: agree on stopping after every step
        L.STOP_CHECK_EVERY = int(arg)
    if name == "pause-step":  # pause before the Nth training step of this process
        at, _, only = arg.partition("@")
        if only in ("", rank):
            calls, forward = [0], T.TrainAugment.forward
            def patched(self, x, at=int(at), calls=calls, forward=forward):
                calls[0] += 1
                if calls[0] == at:
                    wait_for("step")
                return forward(self, x)
            T.TrainAugment.forward = patched
    if name == "hang-epoch":  # hang when the epoch starts (the test kills the process)
        epoch = L.Run.epoch
        def hang(self, e, at=int(arg), epoch=epoch):
            if e == at:
                wait_for("epoch")
            return epoch(self, e)
        L.Run.epoch = hang
    if name == "slow-last-write":  # write half of last.pt, then wait (the test signals)
        save = C._torch_save
        def slow(obj, tmp, save=save):
            if Path(tmp).name.startswith(".last.pt"):
                buf = io.BytesIO()
                torch.save(obj, buf)
                with open(tmp, "wb") as fh:
                    fh.write(buf.getvalue()[: len(buf.getvalue()) // 2])
                    fh.flush()
                wait_for("write")
            return save(obj, tmp)
        C._torch_save = slow
sys.exit(main(argv))
"""


def _config(data, scene, out, **kw) -> TrainConfig:
    return tiny_config(data, scene, out, **{"epochs": 5, **kw})


def _cli(data, scene, out, *extra) -> list[str]:
    return train_cli(data, scene, out, "--eval-every", "0", *extra)


def _env() -> dict:
    # The same number of threads as this process: CPU results then match to the bit.
    return {**os.environ, "OMP_NUM_THREADS": str(torch.get_num_threads()), "PYTHONUNBUFFERED": "1"}


def _child(tmp_path: Path, modes: str, argv: list[str], launcher=None):
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    marks = tmp_path / "marks"
    marks.mkdir(exist_ok=True)
    cmd = [*(launcher or [sys.executable]), str(script), str(marks), modes, *argv]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env()
    )
    return proc, marks


def _wait(path: Path, proc, timeout: float = 600) -> str:
    deadline = time.time() + timeout
    while not path.exists():
        if proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(
                f"the training exited ({proc.returncode}) first:\n{out[-2000:]}{err[-3000:]}"
            )
        if time.time() > deadline:
            proc.kill()
            pytest.fail(f"timed out waiting for {path.name}")
        time.sleep(0.05)
    time.sleep(0.05)
    return path.read_text()


_assert_same_weights = helpers.assert_same_weights


def _records(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture
def writes(monkeypatch) -> CheckpointWrites:
    w = CheckpointWrites()
    monkeypatch.setattr(checkpoint_module, "_torch_save", w)
    return w


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _torchrun() -> list[str]:
    return [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-port",
        str(_free_port()),
    ]


def test_kill_and_resume_from_a_mid_run_last_pt(tiny_data, tmp_path, straight, writes):
    data, scene = tiny_data
    out = tmp_path / "killed"
    proc, marks = _child(
        tmp_path, "hang-epoch=4", _cli(data, scene, out, "--epochs", "5", "--save-every", "2")
    )
    _wait(marks / "at-epoch", proc)
    proc.kill()  # SIGKILL in epoch 4: last.pt is epoch 2's, metrics.jsonl has epoch 3 too
    proc.communicate()
    assert load_checkpoint(out / "last.pt")["epoch"] == 2
    assert [r["epoch"] for r in _records(out)] == [1, 2, 3]
    resumed = train(_config(data, scene, out, save_every=2, resume=True))
    assert writes.seen == [("last.pt", 4), ("last.pt", 5), ("final.pt", 5)]
    run, _ = straight
    for name in ("last.pt", "final.pt"):
        _assert_same_weights(resumed / name, run / name)
    assert [r["epoch"] for r in _records(resumed)] == [1, 2, 3, 4, 5]  # epoch 3 once
    assert [r["loss"] for r in _records(resumed)] == [r["loss"] for r in _records(run)]


def test_sigterm_mid_epoch_stops_after_the_step_and_resumes_exactly(
    tiny_data, tmp_path, straight, capsys
):
    data, scene = tiny_data
    out = tmp_path / "term"
    # 24 frames, batch 8: 3 steps an epoch; the 8th step is epoch 3, step 2.
    proc, marks = _child(tmp_path, "pause-step=8", _cli(data, scene, out, "--epochs", "5"))
    _wait(marks / "at-step", proc)
    proc.send_signal(signal.SIGTERM)
    (marks / "go-step").touch()
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 75, err[-3000:]
    assert "stopped by SIGTERM at epoch 3, step 2/3" in err
    ckpt = load_checkpoint(out / "last.pt")
    model_from_checkpoint(ckpt)  # loads, finite
    assert ckpt["epoch"] == 2
    position = ckpt["position"]
    assert (position["epoch"], position["step"], position["steps"]) == (3, 2, 3)
    assert [r["epoch"] for r in _records(out)] == [1, 2]
    command = shlex.split(err.split("Resume with:")[1].strip().splitlines()[0])
    assert command[:2] == ["hgloc", "train"] and command[-1] != "--overwrite"
    assert "--resume" in command and command[command.index("--out") + 1] == str(out)
    other = [*command[1:], "--seed", "7"]  # the shuffle of the stopped epoch would differ
    assert main(other) == 1
    assert (
        "stopped in the middle of epoch 3 (step 2/3) of a run with --seed 0"
        in capsys.readouterr().err
    )
    assert main(command[1:]) == 0  # the printed command, as it is
    run, _ = straight
    for name in ("last.pt", "final.pt"):
        _assert_same_weights(out / name, run / name)
    assert [r["epoch"] for r in _records(out)] == [1, 2, 3, 4, 5]
    # The loss sums of the epoch's first 2 steps travelled in last.pt: the same means.
    assert [r["loss"] for r in _records(out)] == [r["loss"] for r in _records(run)]


def test_second_sigterm_during_the_write_keeps_the_previous_last_pt(tiny_data, tmp_path):
    data, scene = tiny_data
    out = tmp_path / "twice"
    train(_config(data, scene, out, epochs=1))
    before = (out / "last.pt").read_bytes()
    argv = _cli(data, scene, out, "--epochs", "3", "--resume")
    proc, marks = _child(tmp_path, "pause-step=2,slow-last-write", argv)
    _wait(marks / "at-step", proc)
    proc.send_signal(signal.SIGTERM)  # the first: finish the step, write last.pt
    (marks / "go-step").touch()
    _wait(marks / "at-write", proc)  # half of the new last.pt is in its temporary file
    proc.send_signal(signal.SIGTERM)  # the second: at once
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 128 + signal.SIGTERM, err[-3000:]
    assert "second SIGTERM" in err
    assert (out / "last.pt").read_bytes() == before
    assert not list(out.glob(".*.tmp-*"))
    assert load_checkpoint(out / "last.pt")["epoch"] == 1
    assert main(_cli(data, scene, out, "--epochs", "2", "--resume")) == 0


def test_torchrun_ranks_stop_at_the_same_step_and_resume_exactly(tiny_data, tmp_path):
    data, scene = tiny_data
    ddp = ["--device", "cpu", "--epochs", "2"]  # stopped in the last epoch, resumed to its end
    ref = tmp_path / "ref"
    done = subprocess.run(
        [*_torchrun(), "-m", "hgloc", *_cli(data, scene, ref, *ddp)],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    out = tmp_path / "ddp"
    # Rank 1 alone gets SIGTERM before its 5th step (epoch 2, step 2 of 3 with 4 frames a
    # rank); the ranks agree after every step here (every 10 by default).
    modes = "stop-check-every=1,pause-step=5@1"
    proc, marks = _child(tmp_path, modes, _cli(data, scene, out, *ddp), launcher=_torchrun())
    pid = int(_wait(marks / "at-step", proc))
    os.kill(pid, signal.SIGTERM)
    (marks / "go-step").touch()
    _, err = proc.communicate(timeout=900)
    assert proc.returncode != 0 and "exitcode" in err and ": 75" in err, err[-3000:]
    assert err.count("stopped by") == 2  # both ranks, at the same step
    assert "stopped by SIGTERM at epoch 2, step 2/3" in err
    assert "stopped by a signal to another process at epoch 2, step 2/3" in err
    position = load_checkpoint(out / "last.pt")["position"]
    assert (position["epoch"], position["step"], position["world"]) == (2, 2, 2)
    assert len(position["ranks"]) == 2
    command = err.split("Resume with:")[1].strip().splitlines()[0]
    assert command.startswith("torchrun --nproc-per-node 2 -m hgloc train ")
    again = [*_torchrun(), "-m", "hgloc", *_cli(data, scene, out, *ddp, "--resume")]
    resumed = subprocess.run(again, env=_env(), capture_output=True, text=True, timeout=900)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    for name in ("last.pt", "final.pt"):
        _assert_same_weights(out / name, ref / name)
    assert [r["loss"] for r in _records(out)] == [r["loss"] for r in _records(ref)]
