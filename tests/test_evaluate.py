"""Evaluation outputs, the Table-style printout, localize, and checkpoint errors."""

from __future__ import annotations

import csv
import json

import pytest

from hgloc.cli import main
from hgloc.train import TrainConfig, train


@pytest.fixture(scope="module")
def run(tiny_data, tmp_path_factory):
    data, scene = tiny_data
    out = tmp_path_factory.mktemp("evalrun") / "run"
    return train(TrainConfig(
        data=str(data), scene=scene, out=str(out), model_options={"head": "spp", "hidden": 64},
        encoder_weights=None, crop_size=(32, 32), batch_size=8, epochs=1, workers=0, progress=False,
    ))  # fmt: skip


def test_eval_writes_documented_outputs(tiny_data, run, tmp_path, capsys):
    data, scene = tiny_data
    out = tmp_path / "eval"
    assert main(["eval", "--checkpoint", str(run / "final.pt"), "--data", str(data), "--out", str(out),
                 "--table", str(tmp_path / "t.md"), "--baseline", "--device", "cpu"]) == 0  # fmt: skip
    summary = json.loads((out / "summary.json").read_text())
    for key in ("scene", "model", "frames", "median_translation_m", "median_rotation_deg",
                "mean_translation_m", "mean_rotation_deg", "accuracy", "paper"):  # fmt: skip
        assert key in summary
    assert summary["frames"] == 12 and summary["paper"] is None
    rows = list(csv.DictReader((out / "errors.csv").open()))
    assert (
        len(rows) == 12
        and {"seq", "frame", "translation_error_m", "q_pred_w", "t_true_z"} <= rows[0].keys()
    )
    for png in ("cdf.png", "hist.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "m, " in printed and "°" in printed and "mean-pose" in printed
    table = (tmp_path / "t.md").read_text()
    assert table.count("\n") == 4 and "| tinyroom | hourglasssum-pose |" in table


def test_corrupt_and_foreign_checkpoints(tiny_data, tmp_path, capsys):
    data, _ = tiny_data
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert main(["eval", "--checkpoint", str(bad), "--data", str(data)]) == 1
    assert "bad.pt" in capsys.readouterr().err
    import torch

    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {}}, foreign)
    assert main(["eval", "--checkpoint", str(foreign), "--data", str(data)]) == 1
    assert "not an hgloc checkpoint" in capsys.readouterr().err


def test_checkpoint_from_another_model(tiny_data, run, tmp_path, capsys):
    import torch

    from hgloc.checkpoint import load_checkpoint

    data, _ = tiny_data
    ckpt = load_checkpoint(run / "final.pt")
    ckpt["model_config"] = {**ckpt["model_config"], "fusion": "concat"}  # weights are for "sum"
    other = tmp_path / "other.pt"
    torch.save(ckpt, other)
    assert main(["eval", "--checkpoint", str(other), "--data", str(data)]) == 1
    err = capsys.readouterr().err
    assert "other.pt" in err and "do not match" in err


def test_localize(tiny_data, run, tmp_path, capsys):
    data, scene = tiny_data
    frames = sorted((data.parent / "raw" / scene / "seq-03").glob("*.color.png"))[:3]
    missing = tmp_path / "missing.png"
    depth = frames[0].with_name(
        frames[0].name.replace("color", "depth")
    )  # 16-bit: refused, not fatal
    args = [str(depth), *map(str, frames), str(missing)]
    assert main(["localize", "--checkpoint", str(run / "final.pt"), *args]) == 1
    captured = capsys.readouterr()
    lines = [json.loads(line) for line in captured.out.splitlines()]
    assert [rec["image"] for rec in lines] == list(map(str, frames))
    assert all(len(rec["q"]) == 4 and len(rec["t"]) == 3 and rec["q"][0] >= 0 for rec in lines)
    assert "missing.png" in captured.err and "not an 8-bit colour image" in captured.err
