"""``hgloc demo``'s settings and what it hands each stage; the real run is tests/e2e/test_demo.py.

The stages are replaced by recorders here: nothing is rendered, prepared or trained.
"""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from hgloc.cli import demo
from hgloc.cli.demo import DemoConfig, run_demo
from hgloc.core.errors import HglocError
from hgloc.core.options import add_options, from_args


def test_defaults_fit_a_cpu():
    c = DemoConfig()
    assert (c.out, c.device, c.progress, c.scene) == ("cache/demo", "cpu", "auto", "synthroom")
    assert (c.image_size, c.crop, c.epochs, c.milestones) == (40, 32, 60, (45,))
    assert (c.hidden, c.dropout, c.batch_size, c.beta) == (256, 0.2, 32, 1.0)


def test_only_out_device_and_progress_are_options():
    p = add_options(argparse.ArgumentParser(), DemoConfig)
    dests = {a.dest for a in p._actions} - {"help"}
    assert dests == {"out", "device", "progress"}
    c = from_args(DemoConfig, p.parse_args(["--out", "x", "--progress", "off"]))
    assert c == DemoConfig(out="x", progress="off")
    with pytest.raises(SystemExit):
        p.parse_args(["--device", "tpu"])


@pytest.fixture
def stages(monkeypatch):
    """Replace every stage of the demo; return the calls and the errors evaluate reports."""
    calls: dict = {"synth": [], "prepare": [], "train": [], "evaluate": []}
    result = {"model": (0.1, 2.0), "base": (1.0, 10.0)}

    def summary(t, r):
        return {"median_translation_m": t, "median_rotation_deg": r}

    monkeypatch.setattr(demo, "synth_scene", lambda *a, **kw: calls["synth"].append((a, kw)))
    monkeypatch.setattr(demo, "prepare", lambda c: calls["prepare"].append(c))
    monkeypatch.setattr(demo, "train", lambda c: calls["train"].append(c))
    monkeypatch.setattr(
        demo, "evaluate", lambda c: calls["evaluate"].append(c) or summary(*result["model"])
    )
    monkeypatch.setattr(demo, "mean_pose_baseline", lambda data, scene: summary(*result["base"]))
    monkeypatch.setattr(demo, "demo_table", lambda scene, s, b: f"TABLE {scene}")
    return calls, result


def test_run_demo_hands_each_stage_the_demo_settings(tmp_path, stages, capsys):
    calls, _ = stages
    config = DemoConfig(
        out=str(tmp_path), frames=5, epochs=3, milestones=(2,), seed=4, progress="off"
    )
    assert run_demo(config) == 0
    ((args, kw),) = calls["synth"]
    assert args == (tmp_path / "raw",)
    assert kw["scene"] == "synthroom" and kw["frames"] == 5 and kw["seed"] == 4
    assert kw["train_seqs"] == (1, 2) and kw["test_seqs"] == (3,)
    (p,) = calls["prepare"]
    assert (p.root, p.out, p.scenes, p.image_size) == (
        tmp_path / "raw",
        tmp_path / "data",
        ["synthroom"],
        40,
    )
    (t,) = calls["train"]
    assert t.out == str(tmp_path / "run") and t.encoder_weights is None
    assert t.crop_size == (32, 32) and t.epochs == 3 and t.milestones == (2,)
    assert t.model_options == {
        "head": "spp",
        "hidden": 256,
        "spp_levels": [1, 2, 4],
        "dropout": 0.2,
    }
    assert (t.device, t.workers, t.overwrite, t.seed, t.beta) == ("cpu", 0, True, 4, 1.0)
    (e,) = calls["evaluate"]
    assert e.checkpoint == (tmp_path / "run" / "final.pt",)
    assert (e.data, e.out) == (tmp_path / "data", tmp_path / "eval")
    assert "synthroom" in (e.scene if isinstance(e.scene, (tuple, list)) else (e.scene,))
    out = capsys.readouterr().out
    assert "TABLE synthroom" in out and "the model learned" in out


def test_run_demo_fails_above_half_the_baseline(tmp_path, stages, capsys):
    _, result = stages
    result["model"] = (0.4, 6.0)  # rotation above half of 10 degrees
    assert run_demo(DemoConfig(out=str(tmp_path), progress="off")) == 1
    assert "did NOT reach half the mean-pose errors" in capsys.readouterr().out


def test_run_demo_reuses_a_rendered_scene(tmp_path, stages):
    calls, _ = stages
    (tmp_path / "raw" / "synthroom").mkdir(parents=True)
    (tmp_path / "raw" / "synthroom" / "TestSplit.txt").write_text("sequence3\n")
    run_demo(dataclasses.replace(DemoConfig(), out=str(tmp_path), progress="off"))
    assert calls["synth"] == [] and len(calls["prepare"]) == 1


def test_an_eval_folder_hgloc_cannot_replace_fails_before_training(tmp_path, stages):
    calls, _ = stages
    (tmp_path / "eval").mkdir()
    (tmp_path / "eval" / "summary.json").write_text("{}\n")  # no record: not hgloc's
    with pytest.raises(HglocError, match="summary.json"):
        run_demo(DemoConfig(out=str(tmp_path), progress="off"))
    assert calls["synth"] == [] and calls["train"] == []
