"""Training under torchrun with two gloo processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.helpers import train_cli


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _records(run):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_ddp_two_gloo_processes(tiny_data, tmp_path):
    data, scene = tiny_data
    run = tmp_path / "ddp"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-port",
        str(_free_port()),
        "-m",
        "hgloc",
        *train_cli(
            data,
            scene,
            run,
            "--hidden",
            "128",
            "--epochs",
            "2",
            "--device",
            "cpu",
            "--loss",
            "learned",
        ),
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    recs = _records(run)
    assert [r["epoch"] for r in recs] == [1, 2]
    config = json.loads((run / "config.json").read_text())
    assert config["world_size"] == 2 and config["batch_per_rank"] == 4
    # The learned loss weights moved (their gradients are averaged across ranks).
    assert recs[-1]["s_q"] != -3.0
    assert sorted(p.name for p in run.iterdir() if p.is_file()) == [
        "config.json",
        "final.pt",
        "last.pt",
        "metrics.jsonl",
    ]
