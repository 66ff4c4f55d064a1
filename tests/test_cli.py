"""The hgloc command line: help, exit codes, and the commands not covered elsewhere."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from hgloc.cli.demo import DemoConfig, run_demo
from hgloc.cli.main import COMMANDS, main


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_help(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert "usage: hgloc " + command in capsys.readouterr().out


def test_usage_error_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["prepare", "--root", "x"])
    assert exc.value.code == 2


def test_models_lists_presets(capsys):
    assert main(["models"]) == 0
    out = capsys.readouterr().out
    for name in ("resnet34-pose", "hourglass-pose", "hourglasssum-pose"):
        assert name in out
    assert "229,598,439" in out  # hourglasssum-pose at 224: the ~205M-parameter FC head


def test_synth_then_prepare_cli(tmp_path, capsys):
    raw, data = tmp_path / "raw", tmp_path / "data"
    assert (
        main(
            [
                "synth",
                str(raw),
                "--scene",
                "clir",
                "--frames",
                "3",
                "--train-seqs",
                "1",
                "--test-seqs",
                "2",
            ]
        )
        == 0
    )
    assert (raw / "clir" / "seq-02" / "frame-000002.pose.txt").is_file()
    assert (
        main(["synth", str(raw), "--scene", "clir", "--frames", "3"]) == 1
    )  # exists: no silent overwrite
    assert "already exists" in capsys.readouterr().err
    assert main(["prepare", "--root", str(raw), "--out", str(data), "--workers", "0", "--image-size", "48",
                 "--no-progress"]) == 0  # fmt: skip
    manifest = json.loads((data / "clir" / "manifest.json").read_text())
    assert manifest["splits"]["train"]["frames"] == 3 and min(manifest["image_size"]) == 48
    assert (
        main(
            ["prepare", "--root", str(raw), "--out", str(data), "--scenes", "nope", "--no-progress"]
        )
        == 1
    )
    assert "nope" in capsys.readouterr().err


def test_python_m_hgloc():
    proc = subprocess.run(
        [sys.executable, "-m", "hgloc", "--version"], capture_output=True, text=True
    )
    assert proc.returncode == 0 and proc.stdout.startswith("hgloc ")


@pytest.mark.slow
def test_demo_pipeline_small(tmp_path, capsys):
    # The real demo's sizes take minutes (run by `make demo`); this checks its wiring end to end.
    config = DemoConfig(
        frames=6,
        render_size=(48, 64),
        image_size=32,
        crop=32,
        epochs=2,
        milestones=(1,),
        batch_size=4,
    )
    code = run_demo(tmp_path / "demo", config=config, progress=False)
    out = capsys.readouterr().out
    assert "mean pose of training set" in out and "summary:" in out
    summary = json.loads((tmp_path / "demo" / "eval" / "summary.json").read_text())
    assert summary["scene"] == "synthroom" and summary["frames"] == 6
    assert summary["selected_on"] == "end of schedule" and summary["checkpoint_epoch"] == 2
    # The exit code is the demo's rule: 0 exactly when both medians are at most half the
    # mean-pose baseline's on the same test frames.
    from hgloc.evaluation.evaluate import mean_pose_baseline

    base = mean_pose_baseline(tmp_path / "demo" / "data", "synthroom")
    learned = (
        summary["median_translation_m"] <= 0.5 * base["median_translation_m"]
        and summary["median_rotation_deg"] <= 0.5 * base["median_rotation_deg"]
    )
    assert code == (0 if learned else 1)
