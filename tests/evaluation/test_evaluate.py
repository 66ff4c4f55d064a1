"""hgloc eval: outputs, the Table-style printout, checkpoint errors, and the fail-loudly cases."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

from hgloc.checkpoint import load_checkpoint
from hgloc.cli.main import main
from hgloc.data.readers.posefile import read_poses
from tests import helpers


@pytest.fixture
def run(tiny_run):
    """The tiny 1-epoch run (tests/conftest.py), trained once per session."""
    return tiny_run


def test_eval_writes_documented_outputs(tiny_data, run, tmp_path, capsys):
    data, scene = tiny_data
    out = tmp_path / "eval"
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(run / "final.pt"),
                "--data",
                str(data),
                "--out",
                str(out),
                "--table",
                str(tmp_path / "t.md"),
                "--baseline",
                "--device",
                "cpu",
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "scene",
        "model",
        "frames",
        "median_translation_m",
        "median_rotation_deg",
        "mean_translation_m",
        "mean_rotation_deg",
        "accuracy",
        "paper",
    ):
        assert key in summary
    assert summary["frames"] == 12 and summary["paper"] is None
    rows = list(csv.DictReader((out / "errors.csv").open()))
    assert (
        len(rows) == 12
        and {"seq", "frame", "translation_error_m", "q_pred_w", "t_true_z"} <= rows[0].keys()
    )
    for png in ("cdf.png", "hist.png", "trajectory.png", "errors_over_time.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (out / "uncertainty.png").exists()  # only with --samples
    printed = capsys.readouterr().out
    assert "m, " in printed and "°" in printed and "mean-pose" in printed
    assert (
        f"wrote {out / 'summary.json'}, {out / 'errors.csv'}, {out / 'predictions.txt'}" in printed
    )
    table = (tmp_path / "t.md").read_text()
    assert table.count("\n") == 4 and "| tinyroom | hourglasssum-pose |" in table
    # The predictions in the pose-list format, named like the 7-Scenes files.
    names, q, t = read_poses(out / "predictions.txt")
    assert names[0] == f"seq-03/frame-{int(rows[0]['frame']):06d}.color.png" and len(names) == 12
    q_csv = torch.tensor(
        [[float(r[f"q_pred_{c}"]) for c in "wxyz"] for r in rows], dtype=torch.float64
    )
    t_csv = torch.tensor(
        [[float(r[f"t_pred_{c}"]) for c in "xyz"] for r in rows], dtype=torch.float64
    )
    assert torch.allclose(q, q_csv, atol=1e-6) and torch.allclose(t, t_csv, atol=1e-6)
    assert summary["pose_estimate"] == "one forward pass" and "uncertainty" not in summary
    # A second run into the same folder replaces hgloc's own files.
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(run / "final.pt"),
                "--data",
                str(data),
                "--out",
                str(out),
                "--table",
                str(tmp_path / "t.md"),
                "--device",
                "cpu",
            ]
        )
        == 0
    )


def test_eval_table_refuses_to_replace_a_checkpoint(tiny_data, run, tmp_path, capsys):
    """``--table RUN/final.pt`` used to replace the checkpoint with a 175-byte table."""
    data, _ = tiny_data
    ckpt = run / "final.pt"
    before = ckpt.read_bytes()
    code = main(
        [
            "eval",
            "--checkpoint",
            str(ckpt),
            "--data",
            str(data),
            "--table",
            str(ckpt),
            "--out",
            str(tmp_path / "eval"),
            "--device",
            "cpu",
        ]
    )
    assert code == 1
    err = capsys.readouterr().err
    assert f"{ckpt}: exists and is not a results table written by hgloc" in err
    assert ckpt.read_bytes() == before
    assert not (tmp_path / "eval").exists()  # refused before any work


@pytest.mark.parametrize(
    "name, content",
    [
        ("summary.json", b"[1, 2]\n"),
        ("errors.csv", b"a,b\n1,2\n"),
        ("predictions.txt", b"\x00\x01"),
        ("trajectory.png", b"\x89PNG\r\n\x1a\nnot ours"),
        ("cdf.png", b"GIF89a"),
    ],
)
def test_eval_refuses_to_replace_foreign_outputs(tiny_data, run, tmp_path, capsys, name, content):
    data, _ = tiny_data
    out = tmp_path / "eval"
    out.mkdir()
    (out / name).write_bytes(content)
    args = ["eval", "--checkpoint", str(run / "final.pt"), "--data", str(data), "--out", str(out)]
    assert main([*args, "--device", "cpu"]) == 1
    assert f"{out / name}: exists and is not" in capsys.readouterr().err
    assert (out / name).read_bytes() == content
    assert sorted(p.name for p in out.iterdir()) == [name]  # nothing else written


def test_eval_samples_adds_uncertainty(tiny_data, run, tmp_path, capsys):
    stats = pytest.importorskip("scipy.stats")
    data, _ = tiny_data
    out = tmp_path / "eval"
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(run / "final.pt"),
                "--data",
                str(data),
                "--out",
                str(out),
                "--samples",
                "4",
                "--device",
                "cpu",
                "--batch-size",
                "5",
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    u = summary["uncertainty"]
    assert summary["pose_estimate"] == "mean of 4 Monte Carlo dropout passes"
    assert u["samples"] == 4 and u["sparsification"]["fractions"][0] == 0.1
    assert len(u["sparsification"]["rotation_deg"]["by_spread"]) == 10
    assert set(u["single_pass"]) == {
        "median_translation_m",
        "median_rotation_deg",
        "invalid_frames",
    }
    rows = list(csv.DictReader((out / "errors.csv").open()))
    spread = [float(r["translation_spread_m"]) for r in rows]
    err = [float(r["translation_error_m"]) for r in rows]
    assert all(v > 0 for v in spread)
    assert abs(u["spearman_translation"] - stats.spearmanr(spread, err).statistic) < 1e-5
    assert u["sparsification"]["translation_m"]["by_spread"][-1] == pytest.approx(
        summary["median_translation_m"], abs=1e-6
    )
    assert (out / "uncertainty.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "uncertainty (4 dropout samples): Spearman" in capsys.readouterr().out
    # The batch size does not change the samples (one fixed set of masks per sample).
    out2 = tmp_path / "eval2"
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(run / "final.pt"),
                "--data",
                str(data),
                "--out",
                str(out2),
                "--samples",
                "4",
                "--device",
                "cpu",
                "--batch-size",
                "64",
            ]
        )
        == 0
    )
    assert json.loads((out2 / "summary.json").read_text())["uncertainty"][
        "spearman_translation"
    ] == (pytest.approx(u["spearman_translation"], abs=1e-6))
    assert (
        main(["eval", "--checkpoint", str(run / "final.pt"), "--data", str(data), "--samples", "1"])
        == 2
    )
    assert "at least 2" in capsys.readouterr().err


def test_eval_config_matches_the_command_line(tiny_data, run, tmp_path):
    import argparse

    from hgloc.core.options import add_options, from_args
    from hgloc.evaluation.evaluate import EvalConfig, evaluate_many

    parser = add_options(argparse.ArgumentParser(), EvalConfig)
    config = from_args(
        EvalConfig,
        parser.parse_args(["--checkpoint", "a.pt", "b.pt", "--data", "d", "--scene", "x, y"]),
    )
    assert config.checkpoint == (Path("a.pt"), Path("b.pt")) and config.scene == ("x", "y")
    assert (config.batch_size, config.device, config.workers, config.samples) == (64, "auto", 0, 0)
    assert config.out is None and config.table is None and not config.baseline
    # Several checkpoints: one sub-folder each, as 'hgloc eval' does.
    data, _ = tiny_data
    seen = []
    summaries = evaluate_many(
        EvalConfig(
            checkpoint=[run / "final.pt", run / "last.pt"],
            data=data,
            out=tmp_path / "ev",
            device="cpu",
            baseline=True,
            progress="off",
        ),
        on_result=seen.append,
    )
    assert [s["model"] for s in summaries] == [
        "hourglasssum-pose",
        "hourglasssum-pose",
        "mean-pose",
    ]
    assert seen == summaries
    assert sorted(p.name for p in (tmp_path / "ev").iterdir()) == ["00_run_own", "01_run_own"]
    with pytest.raises(ValueError, match="batch_size"):
        EvalConfig(checkpoint=["a"], data="d", batch_size=0)


def test_non_finite_predictions_are_skipped_with_a_warning(tiny_data, run, tmp_path, monkeypatch):
    import hgloc.evaluation.evaluate as ev

    data, scene = tiny_data
    real = ev.model_from_checkpoint

    def broken(ckpt, path):
        model = real(ckpt, path)
        forward = model.forward

        def nan_first(x):
            q, t = forward(x)
            t = t.clone()
            t[:3] = float("nan")
            return q, t

        model.forward = nan_first
        return model

    monkeypatch.setattr(ev, "model_from_checkpoint", broken)
    out = tmp_path / "eval"
    with pytest.warns(UserWarning) as caught:
        summary = ev.evaluate(
            ev.EvalConfig(
                checkpoint=run / "final.pt",
                data=data,
                scene=scene,
                out=out,
                device="cpu",
                progress=False,
            )
        )
    messages = " ".join(str(w.message) for w in caught)
    assert (
        "3 of 12 frame(s) with a non-finite prediction are left out of trajectory.png" in messages
    )
    assert "3 frame(s) without a finite predicted pose are left out" in messages
    assert (
        json.loads((out / "summary.json").read_text())["invalid_frames"]
        == 3
        == summary["invalid_frames"]
    )
    assert len(read_poses(out / "predictions.txt")[0]) == 9
    assert (out / "trajectory.png").exists()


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


_checkpoint = helpers.tiny_checkpoint


def _zero_q(model):
    with torch.no_grad():
        model.regressor.fc_q.weight.zero_()
        model.regressor.fc_q.bias.zero_()


def test_eval_of_a_model_predicting_zero_quaternions_writes_its_summary(
    tiny_data, tmp_path, capsys
):
    # --lr 1e6 once left a model whose q was (0, 0, 0, 0): eval reported 0 deg, then died on
    # a plot after writing errors.csv but no summary.json.
    data, _ = tiny_data
    ckpt = _checkpoint(tiny_data, tmp_path / "zero.pt", _zero_q)
    out = tmp_path / "eval"
    with pytest.warns(UserWarning, match="no frame has finite errors"):
        code = main(
            [
                "eval",
                "--checkpoint",
                str(ckpt),
                "--data",
                str(data),
                "--out",
                str(out),
                "--device",
                "cpu",
            ]
        )
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["invalid_frames"] == summary["frames"] == 12
    assert summary["median_rotation_deg"] == float("inf")
    assert all(v == 0 for v in summary["accuracy"].values())


def test_eval_and_localize_refuse_non_finite_weights_by_name(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    good = _checkpoint(tiny_data, tmp_path / "good.pt")
    ckpt = load_checkpoint(good)
    key = next(k for k in ckpt["model"] if k.endswith("fc_q.weight"))
    ckpt["model"][key][0, 0] = float("nan")
    bad = tmp_path / "diverged.pt"
    torch.save(ckpt, bad)  # as an old, diverged run would have left it
    frame = next((data.parent / "raw" / scene / "seq-03").glob("*.color.png"))
    for argv in (
        ["eval", "--checkpoint", str(bad), "--data", str(data)],
        ["localize", "--checkpoint", str(bad), str(frame)],
    ):
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert "diverged.pt" in err and "non-finite weights" in err


def test_eval_table_never_replaces_a_checkpoint(tiny_data, tmp_path, capsys):
    data, _ = tiny_data
    ckpt = _checkpoint(tiny_data, tmp_path / "final.pt")
    before = ckpt.read_bytes()
    assert main(["eval", "--checkpoint", str(ckpt), "--data", str(data), "--table", str(ckpt)]) == 1
    assert "final.pt" in capsys.readouterr().err
    assert ckpt.read_bytes() == before


def test_the_summarys_paper_block_and_beta_label():
    from hgloc.evaluation.evaluate import _paper_block

    model = {
        "name": "hourglasssum-pose",
        "fusion": "sum",
        "head": "conv",
        "hidden": 2048,
        "dropout": 0.5,
        "weights": "imagenet",
        "input_size": [224, 224],
    }
    train = {"loss": "beta", "beta": 3.0, "beta_source": "training poses"}
    block = _paper_block({"model_config": model, "train_config": train}, "chess", {}, "7scenes")
    assert block["paper"]["method"] == "HourglassSum-Pose" and "paper_note" not in block
    assert (block["beta"], block["beta_source"]) == (3.0, "training poses")
    learned = {
        **train,
        "loss": "learned",
        "beta_source": "paper test results",
        "beta_note": "beta derived from the paper's test results",
    }
    block = _paper_block({"model_config": model, "train_config": learned}, "chess", {}, "7scenes")
    assert block["paper"] is None
    assert block["paper_note"] == "paper: not this variant (loss learned)"
    assert block["beta_note"] == "beta derived from the paper's test results"
    other = _paper_block({"model_config": model, "train_config": train}, "chess", {}, "cambridge")
    assert other["paper"] is None and "paper_note" not in other
