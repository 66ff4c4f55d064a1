"""Training end to end on a tiny synthetic scene: learning, resume, DDP, records, bad input."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import pytest
import torch

from hgloc.checkpoint import load_checkpoint, model_from_checkpoint
from hgloc.cli.main import main
from hgloc.data.shards import ShardDataset
from hgloc.errors import CheckpointError
from hgloc.evaluation.evaluate import mean_pose_baseline, predict
from hgloc.metrics import pose_errors, summarize
from hgloc.training.config import TrainConfig
from hgloc.training.train import train

SMALL = {"head": "spp", "hidden": 128, "spp_levels": [1, 2]}


def _config(data, scene, out, **kw) -> TrainConfig:
    base = dict(
        data=str(data), scene=scene, out=str(out), model="hourglasssum-pose", model_options=SMALL,
        encoder_weights=None, crop_size=(32, 32), batch_size=8, epochs=2, workers=0,
        eval_every=0, progress=False, seed=1,
    )  # fmt: skip
    base.update(kw)
    return TrainConfig(**base)


def _free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _records(run):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_training_fits_and_beats_mean_pose(tiny_data, tmp_path):
    data, scene = tiny_data
    # Without dropout the training loss is a clean signal of fitting.
    options = {**SMALL, "dropout": 0.0}
    config = _config(data, scene, tmp_path / "run", epochs=30, milestones=(25,), beta=1.0, lr=3e-3,
                     monitor_test=True)  # fmt: skip
    run = train(dataclasses.replace(config, model_options=options))
    recs = _records(run)
    assert [r["epoch"] for r in recs] == list(range(1, 31))
    assert recs[-1]["loss"] < 0.3 * recs[0]["loss"]
    assert {"loss", "loss_t", "loss_q", "lr", "time_s", "images_per_s"} <= recs[0].keys()
    assert "test" in recs[-1] and "val" not in recs[-1] and recs[-1]["lr"] == pytest.approx(3e-4)
    for name in ("config.json", "metrics.jsonl", "last.pt", "final.pt"):
        assert (run / name).is_file()
    assert not (run / "best.pt").exists()  # no validation split: nothing to choose
    config = json.loads((run / "config.json").read_text())
    assert config["model_config"]["name"] == "hourglasssum-pose" and config["beta"] == 1.0
    # Lean final.pt, full last.pt.
    assert "optimizer" not in load_checkpoint(run / "final.pt")
    assert "optimizer" in load_checkpoint(run / "last.pt")
    # On the frames it fitted, the model is far better than predicting the mean pose.
    ckpt = load_checkpoint(run / "last.pt")
    model = model_from_checkpoint(ckpt)
    ds = ShardDataset(data, scene, "train")
    pred = predict(
        model, ds, (32, 32), ckpt["stats"]["mean"], ckpt["stats"]["std"], torch.device("cpu")
    )
    fit = summarize(*pose_errors(pred["q_pred"], pred["t_pred"], pred["q_true"], pred["t_true"]))
    q, t = ds.poses()
    q_mean = q.mean(0, keepdim=True).expand_as(q)
    base = summarize(*pose_errors(q_mean, t.mean(0, keepdim=True).expand_as(t), q, t))
    assert fit["median_translation_m"] < 0.5 * base["median_translation_m"]
    assert fit["median_rotation_deg"] < 0.5 * base["median_rotation_deg"]
    assert mean_pose_baseline(data, scene)["median_translation_m"] > 0.1


def test_resume_gives_identical_weights(tiny_data, tmp_path):
    data, scene = tiny_data
    straight = train(_config(data, scene, tmp_path / "a", epochs=2))
    train(_config(data, scene, tmp_path / "b", epochs=1))
    resumed = train(_config(data, scene, tmp_path / "b", epochs=2, resume=True))
    a, b = load_checkpoint(straight / "last.pt"), load_checkpoint(resumed / "last.pt")
    assert a["model"].keys() == b["model"].keys()
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert [r["epoch"] for r in _records(resumed)] == [1, 2]
    assert _records(straight)[1]["loss"] == _records(resumed)[1]["loss"]


def test_resume_rejects_other_model(tiny_data, tmp_path):
    data, scene = tiny_data
    train(_config(data, scene, tmp_path / "r", epochs=1))
    code = main([
        "train", "--data", str(data), "--scene", scene, "--out", str(tmp_path / "r"), "--model", "hourglass-pose",
        "--head", "spp", "--hidden", "128", "--encoder-weights", "none", "--crop-size", "32", "--epochs", "2",
        "--batch-size", "8", "--workers", "0", "--resume", "--no-progress",
    ])  # fmt: skip
    assert code == 1


def test_bad_scene_and_missing_shards(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    args = [
        "train",
        "--data",
        str(data),
        "--out",
        str(tmp_path / "x"),
        "--encoder-weights",
        "none",
        "--no-progress",
    ]
    assert main([*args, "--scene", "nosuchscene"]) == 1
    assert "nosuchscene" in capsys.readouterr().err
    broken = tmp_path / "broken"
    (broken / scene).mkdir(parents=True)
    (broken / scene / "manifest.json").write_text((data / scene / "manifest.json").read_text())
    assert main(["train", "--data", str(broken), "--scene", scene, "--out", str(tmp_path / "y"),
                 "--encoder-weights", "none", "--no-progress"]) == 1  # fmt: skip
    assert ".h5" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["train", "--data", str(data)])
    assert exc.value.code == 2


@pytest.mark.slow
def test_ddp_two_gloo_processes(tiny_data, tmp_path):
    data, scene = tiny_data
    run = tmp_path / "ddp"
    cmd = [
        sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port", str(_free_port()),
        "-m", "hgloc", "train", "--data", str(data), "--scene", scene, "--out", str(run),
        "--head", "spp", "--hidden", "128", "--spp-levels", "1,2", "--encoder-weights", "none",
        "--crop-size", "32", "--epochs", "2", "--batch-size", "8", "--workers", "0", "--device", "cpu",
        "--loss", "learned", "--no-progress",
    ]  # fmt: skip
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


def test_bad_settings_are_clear_errors(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    base = ["train", "--data", str(data), "--scene", scene, "--out", str(tmp_path / "x"), "--encoder-weights",
            "none", "--head", "spp", "--workers", "0", "--no-progress"]  # fmt: skip
    for extra, message in [
        (["--crop-size", "64"], "larger than the prepared images"),
        (["--crop-size", "32", "--batch-size", "1"], "BatchNorm needs at least 2"),
        (["--crop-size", "32", "--beta", "0"], "--beta must be positive"),
    ]:
        assert main([*base, *extra]) == 1
        assert message in capsys.readouterr().err
    assert not (tmp_path / "x" / "config.json").exists()


def test_resume_with_other_loss_and_torn_metrics(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    run = train(_config(data, scene, tmp_path / "r", epochs=1))
    with open(run / "metrics.jsonl", "a") as f:
        f.write('{"epoch": 2, "lo')  # a line cut short by a kill
    resumed = train(_config(data, scene, tmp_path / "r", epochs=2, resume=True))
    assert [r["epoch"] for r in _records(resumed)] == [1, 2]
    with pytest.raises(CheckpointError, match="--loss beta"):
        train(_config(data, scene, tmp_path / "r", epochs=3, resume=True, loss="learned"))


def test_optimizer_state_takes_the_parameter_layout():
    from hgloc.checkpoint import match_state_layout as _match_state_layout

    p = torch.nn.Parameter(torch.randn(2, 3, 4, 4))
    opt = torch.optim.Adam([p], fused=True)
    p.grad = torch.randn_like(p)
    opt.step()
    state = opt.state[p]
    state["exp_avg"] = state["exp_avg"].contiguous(memory_format=torch.channels_last)
    before = state["exp_avg"].clone()
    _match_state_layout(opt)
    assert opt.state[p]["exp_avg"].stride() == p.stride()
    assert torch.equal(opt.state[p]["exp_avg"], before)


def test_best_checkpoint_written_even_if_validation_is_nan(tiny_data, tmp_path, monkeypatch):
    import hgloc.training.validation as validation

    data, scene = tiny_data
    nan = {
        k: float("nan")
        for k in (
            "median_translation_m",
            "median_rotation_deg",
            "mean_translation_m",
            "mean_rotation_deg",
        )
    }
    monkeypatch.setattr(validation.Evaluator, "_run", lambda *a, **k: dict(nan))
    run = train(_config(data, scene, tmp_path / "n", epochs=2, eval_every=1, val="auto"))
    assert load_checkpoint(run / "best.pt")["epoch"] == 2
