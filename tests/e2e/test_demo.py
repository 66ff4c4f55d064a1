"""hgloc demo end to end at tiny sizes: synth -> prepare -> train -> eval."""

from __future__ import annotations

import json

import pytest

from hgloc.cli.demo import DemoConfig, run_demo


@pytest.mark.slow
def test_demo_pipeline_small(tmp_path, capsys):
    # The real demo's sizes take minutes (run by `make demo`); this checks its wiring end to end.
    config = DemoConfig(
        out=tmp_path / "demo",
        progress="off",
        frames=6,
        render_size=(48, 64),
        image_size=32,
        crop=32,
        epochs=2,
        milestones=(1,),
        batch_size=4,
    )
    code = run_demo(config)
    out = capsys.readouterr().out
    assert "mean pose of training set" in out and "summary:" in out
    summary = json.loads((tmp_path / "demo" / "eval" / "summary.json").read_text())
    assert summary["scene"] == "synthroom" and summary["frames"] == 6
    assert summary["selected_on"] == "end of schedule" and summary["checkpoint_epoch"] == 2
    # The exit code is the demo's rule: 0 exactly when both medians are at most half the
    # mean-pose baseline's on the same test frames.
    from hgloc.evaluation.baseline import mean_pose_baseline

    base = mean_pose_baseline(tmp_path / "demo" / "data", "synthroom")
    learned = (
        summary["median_translation_m"] <= 0.5 * base["median_translation_m"]
        and summary["median_rotation_deg"] <= 0.5 * base["median_rotation_deg"]
    )
    assert code == (0 if learned else 1)
