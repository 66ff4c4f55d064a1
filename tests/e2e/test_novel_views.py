"""hgloc train --novel-views and hgloc views, end to end on a tiny synthetic scene with depth."""

from __future__ import annotations

import json
import os
import signal

import pytest
import torch

from hgloc.checkpoint import load_checkpoint
from hgloc.cli.main import main
from hgloc.core.errors import Preempted
from hgloc.data.readers.posefile import read_poses
from hgloc.training import train as train_module
from hgloc.training.train import train
from tests.helpers import tiny_config, train_cli


def _weights(run):
    return load_checkpoint(run / "last.pt")["model"]


VIEWS = {"novel_views": 0.5, "seed": 3}


def test_novel_views_train_record_and_resume_mid_epoch_exactly(
    tiny_depth_data, tmp_path, monkeypatch
):
    """Stopped by SIGTERM after step 1 of epoch 2 and resumed, a run with novel views equals
    one never stopped: each step's motions derive from (seed, epoch, rank, step) alone."""
    data, scene = tiny_depth_data
    straight = train(tiny_config(data, scene, tmp_path / "a", **VIEWS))
    config = json.loads((straight / "config.json").read_text())
    assert (config["novel_views"], config["view_shift"], config["view_rot"]) == (0.5, 0.1, 5.0)
    assert config["view_min_valid"] == 0.5
    records = (straight / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(r)["epoch"] for r in records] == [1, 2]  # the steps of a plain run
    forward, calls = train_module.TrainAugment.forward, [0]

    def signal_at_step_4(self, x):
        calls[0] += 1
        if calls[0] == 4:  # epoch 2, step 1 (3 steps an epoch)
            os.kill(os.getpid(), signal.SIGTERM)
        return forward(self, x)

    monkeypatch.setattr(train_module.TrainAugment, "forward", signal_at_step_4)
    with pytest.raises(Preempted, match="at epoch 2, step 1/3"):
        train(tiny_config(data, scene, tmp_path / "b", **VIEWS))
    monkeypatch.setattr(train_module.TrainAugment, "forward", forward)
    resumed = train(tiny_config(data, scene, tmp_path / "b", resume=True, **VIEWS))
    a, b = _weights(straight), _weights(resumed)
    assert all(torch.equal(a[k], b[k]) for k in a)
    # eval's summary.json says how the weights were trained.
    assert (
        main(
            [
                "eval",
                "--data",
                str(data),
                "--scene",
                scene,
                "--checkpoint",
                str(straight / "final.pt"),
                "--out",
                str(tmp_path / "ev"),
                "--progress",
                "off",
            ]
        )
        == 0
    )
    summary = json.loads((tmp_path / "ev" / "summary.json").read_text())
    assert summary["novel_views"] == {
        "novel_views": 0.5,
        "view_shift": 0.1,
        "view_rot": 5.0,
        "view_min_valid": 0.5,
    }


def test_novel_views_without_depth_exit_1_before_work(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    code = main(train_cli(data, scene, tmp_path / "run", "--epochs", "1", "--novel-views", "0.5"))
    err = capsys.readouterr().err
    assert code == 1 and "prepare --depth" in err and "no depth" in err
    assert not (tmp_path / "run" / "config.json").exists()


def test_views_writes_pngs_and_a_pose_list(tiny_depth_data, tmp_path, capsys):
    data, scene = tiny_depth_data
    out = tmp_path / "views"
    assert main(["views", str(data), "--scene", scene, "--out", str(out), "--count", "3"]) == 0
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == ["view-0000.png", "view-0001.png", "view-0002.png"]
    names, q, t = read_poses(out / "poses.txt")
    assert names == pngs and q.shape == (3, 4) and t.shape == (3, 3)
    rows = json.loads((out / "views.json").read_text())["views"]
    assert len(rows) == 3 and all(0 < r["valid"] <= 1 for r in rows)
    assert (
        main(
            ["views", str(data.parent / "nowhere"), "--scene", scene, "--out", str(tmp_path / "v2")]
        )
        == 1
    )
