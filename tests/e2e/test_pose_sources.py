"""Pose sources end to end: prepare --pose-source, train --pose-source, eval --truth."""

from __future__ import annotations

import json

import pytest

from hgloc.checkpoint import load_checkpoint
from hgloc.cli.main import main
from hgloc.synth import synth_scene
from hgloc.training.train import train
from tests.helpers import tiny_config, train_cli, write_pgt_files


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("sources")
    synth_scene(
        root / "raw",
        scene="room",
        train_seqs=(1, 2),
        test_seqs=(3,),
        frames=6,
        seed=0,
        image_size=(48, 64),
        progress=False,
    )
    # An "SfM" truth 100 m away from the original: which set a run uses shows at once.
    write_pgt_files(root / "raw" / "room", root / "pgt" / "sfm" / "7scenes", shift=(100, 0, 0))
    assert (
        main(
            [
                "prepare",
                "--root",
                str(root / "raw"),
                "--out",
                str(root / "data"),
                "--workers",
                "0",
                "--image-size",
                "32",
                "--no-progress",
                "--pose-source",
                "original,sfm",
                "--pgt",
                str(root / "pgt"),
            ]
        )
        == 0
    )
    return root / "data"


def test_train_pose_source_picks_the_set_and_eval_truth_prints_both(data, tmp_path, capsys):
    run = train(tiny_config(data, "room", tmp_path / "sfm", epochs=1, pose_source="sfm"))
    assert json.loads((run / "config.json").read_text())["pose_source"] == "sfm"
    assert load_checkpoint(run / "final.pt")["train_config"]["pose_source"] == "sfm"
    argv = [
        "eval",
        "--checkpoint",
        str(run / "final.pt"),
        "--data",
        str(data),
        "--device",
        "cpu",
        "--out",
        str(tmp_path / "ev"),
        "--truth",
        "sfm,original",
    ]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "| scene | model | frames | truth: sfm * | truth: original |" in out
    summary = json.loads((tmp_path / "ev" / "summary.json").read_text())
    block = summary["truth"]
    assert block["trained_on"] == "sfm" and list(block["sources"]) == ["sfm", "original"]
    # The main result is against the trained-on set; the original is ~100 m from it.
    assert summary["median_translation_m"] == block["sources"]["sfm"]["median_translation_m"]
    # The two truths are 100 m apart, so the two columns' errors add up to at least that.
    errs = [block["sources"][s]["median_translation_m"] for s in ("sfm", "original")]
    assert sum(errs) > 99 and abs(errs[0] - errs[1]) > 1


def test_default_run_uses_the_first_set_and_unknown_sets_are_refused(data, tmp_path, capsys):
    run = tmp_path / "orig"
    assert main(train_cli(data, "room", run, "--epochs", "1", "--eval-every", "0")) == 0
    assert json.loads((run / "config.json").read_text())["pose_source"] == "original"
    capsys.readouterr()
    assert (
        main(
            ["eval", "--checkpoint", str(run / "final.pt"), "--data", str(data), "--truth", "dslam"]
        )
        == 1
    )
    assert "--truth dslam: no such pose set (has: original, sfm" in capsys.readouterr().err
    assert main(train_cli(data, "room", tmp_path / "x", "--pose-source", "dslam")) == 1
    assert "no pose set 'dslam'" in capsys.readouterr().err
