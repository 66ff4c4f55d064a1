"""Training then evaluation end to end on the tiny scene: fitting, and the summary's provenance."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from hgloc.checkpoint import load_checkpoint, model_from_checkpoint
from hgloc.data.shards import ShardDataset
from hgloc.evaluation.baseline import mean_pose_baseline
from hgloc.evaluation.evaluate import EvalConfig
from hgloc.evaluation.predict import predict
from hgloc.metrics import pose_errors, summarize
from hgloc.training.train import train
from tests import helpers

SMALL = helpers.SPP_128
_config = helpers.small_config
_records = helpers.metrics_records


@pytest.mark.slow
def test_training_fits_and_beats_mean_pose(tiny_data, tmp_path):
    data, scene = tiny_data
    # Without dropout the training loss is a clean signal of fitting.
    options = {**SMALL, "dropout": 0.0}
    config = _config(
        data,
        scene,
        tmp_path / "run",
        epochs=30,
        milestones=(25,),
        beta=1.0,
        lr=3e-3,
        monitor_test=True,
    )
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


_protocol_config = helpers.protocol_config


def test_summary_states_its_provenance(tiny_data, tmp_path):
    from hgloc.evaluation.evaluate import evaluate

    data, scene = tiny_data
    run = train(
        _protocol_config(data, scene, tmp_path / "p", val="auto", epochs=1, precision="bf16")
    )
    final = evaluate(
        EvalConfig(checkpoint=run / "final.pt", data=data, out=tmp_path / "e1", progress=False)
    )
    assert final["checkpoint_epoch"] == 1 and final["selected_on"] == "end of schedule"
    assert final["precision"] == "bf16" and final["eval_precision"] == "fp32"
    best = evaluate(EvalConfig(checkpoint=run / "best.pt", data=data, progress=False))
    assert best["selected_on"].startswith("validation: ")
    saved = json.loads((tmp_path / "e1" / "summary.json").read_text())
    assert {"checkpoint_epoch", "selected_on", "precision"} <= saved.keys()
