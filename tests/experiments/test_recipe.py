"""The recipe machinery without training: settings, parser, data, the report, run_recipe's errors.

Whole recipes (training included) run in tests/e2e/test_recipes.py.
"""

from __future__ import annotations

import json

import pytest

from hgloc.core.errors import DataError
from hgloc.experiments import recipe
from hgloc.experiments import runs as launch_module
from hgloc.experiments.recipe import (
    RecipeConfig,
    protocol_note,
    recipe_parser,
    resolve_data,
    run_recipe,
    train_variant,
)
from hgloc.experiments.variants import Variant


def test_paths_are_paths():
    c = RecipeConfig(out="o", data="d")
    assert c.out.as_posix() == "o" and c.data.as_posix() == "d"
    assert RecipeConfig(out="o").data.as_posix() == "cache/7scenes"


def test_resolved_settings_paper_and_smoke(tmp_path):
    paper, smoke = RecipeConfig(out=tmp_path), RecipeConfig(out=tmp_path, smoke=True)
    assert (paper.resolved_epochs(), smoke.resolved_epochs()) == (120, 1)
    assert (paper.resolved_crop_size(), smoke.resolved_crop_size()) == ((224, 224), (32, 32))
    assert (paper.resolved_batch_size(), smoke.resolved_batch_size()) == (40, 8)
    given = RecipeConfig(out=tmp_path, smoke=True, epochs=3, crop_size=[16, 24], batch_size=2)
    assert given.resolved_epochs() == 3
    assert given.resolved_crop_size() == (16, 24)
    assert given.resolved_batch_size() == 2


@pytest.mark.parametrize(
    ("given", "want"),
    [("imagenet", "imagenet"), ("none", None), ("None", None), ("w.pth", "w.pth")],
)
def test_resolved_encoder_weights(tmp_path, given, want):
    assert RecipeConfig(out=tmp_path, encoder_weights=given).resolved_encoder_weights() == want


def test_scene_list_and_eval_device(tmp_path):
    assert RecipeConfig(out=tmp_path).scene_list() == []
    assert RecipeConfig(out=tmp_path, scenes="chess,,fire").scene_list() == ["chess", "fire"]
    assert RecipeConfig(out=tmp_path, device="cpu").eval_device() == "cpu"
    assert RecipeConfig(out=tmp_path, device="cuda").eval_device() == "auto"
    assert RecipeConfig(out=tmp_path).eval_device() == "auto"


def test_recipe_parser(tmp_path):
    p = recipe_parser("Compare things.", precision="tf32")
    assert p.description == "Compare things."
    args = p.parse_args(["--out", str(tmp_path), "--crop-size", "64", "--smoke"])
    assert args.precision == "tf32" and args.crop_size == (64, 64) and args.smoke is True
    assert recipe_parser("x").parse_args(["--out", "o"]).precision == "auto"
    with pytest.raises(SystemExit):
        p.parse_args([])  # --out is required


def test_resolve_data_given_scenes(tmp_path):
    c = RecipeConfig(out=tmp_path, data=tmp_path / "d", scenes="b,a")
    assert resolve_data(c) == (tmp_path / "d", ["b", "a"])


def test_resolve_data_every_prepared_scene(tmp_path):
    for name in ("fire", "chess"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "manifest.json").write_text("{}")
    (tmp_path / "other").mkdir()
    assert resolve_data(RecipeConfig(out=tmp_path, data=tmp_path)) == (tmp_path, ["chess", "fire"])


def test_resolve_data_nothing_prepared(tmp_path):
    with pytest.raises(SystemExit, match=rf"no prepared scene in {tmp_path}: run 'hgloc prepare'"):
        resolve_data(RecipeConfig(out=tmp_path, data=tmp_path))


def test_train_variant_skips_a_finished_run(tmp_path, monkeypatch):
    monkeypatch.setattr(launch_module, "train", lambda c: pytest.fail("trained a finished run"))
    (tmp_path / "final.pt").write_bytes(b"")
    assert (
        train_variant(RecipeConfig(out=tmp_path), tmp_path, "s", Variant("v"), tmp_path) == tmp_path
    )


def test_train_variant_trains_with_the_variant_config(tmp_path, monkeypatch, capsys):
    seen = []
    monkeypatch.setattr(launch_module, "train", lambda c: seen.append(c) or "RUN")
    run = tmp_path / "runs" / "v" / "s"
    got = train_variant(
        RecipeConfig(out=tmp_path), tmp_path, "s", Variant("v", train={"lr": 2.0}), run
    )
    assert got == "RUN"
    assert seen[0].out == str(run) and seen[0].lr == 2.0 and seen[0].scene == "s"
    assert capsys.readouterr().out == f"train v/s -> {run}\n"


def test_train_variant_preempted_says_the_recipe_resumes(tmp_path, monkeypatch):
    def stop(c):
        raise launch_module.Preempted("hgloc train --resume")

    monkeypatch.setattr(launch_module, "train", stop)
    with pytest.raises(launch_module.Preempted) as info:
        train_variant(RecipeConfig(out=tmp_path), tmp_path, "s", Variant("v"), tmp_path / "r")
    assert str(info.value) == (
        "hgloc train --resume\n(or rerun this recipe: it resumes every unfinished run)"
    )
    assert info.value.exit_code == 75


def test_protocol_note():
    note = protocol_note(
        [
            {"checkpoint_epoch": 120, "selected_on": "end of schedule"},
            {"checkpoint_epoch": 60, "selected_on": "end of schedule"},
        ]
    )
    assert note == (
        "Reported: each run's checkpoint at epoch 120, 60 (selected on: end of schedule), "
        "evaluated on the whole test split of each scene. No choice was made on the test split."
    )


def test_run_variants_reuses_finished_evaluations(tmp_path, monkeypatch):
    monkeypatch.setattr(launch_module, "train", lambda c: pytest.fail("trained a finished run"))
    monkeypatch.setattr(
        launch_module, "evaluate", lambda c: pytest.fail("evaluated a finished run")
    )
    done = tmp_path / "runs" / "v1" / "chess" / "eval"
    done.mkdir(parents=True)
    (done / "summary.json").write_text(json.dumps({"scene": "chess", "frames": 5}))
    config = RecipeConfig(out=tmp_path, data=tmp_path, scenes="chess")
    (summary,) = recipe.run_variants(config, [Variant("v1")])
    assert summary["scene"] == "chess" and summary["frames"] == 5 and summary["variant"] == "v1"


SUMMARY = {
    "scene": "chess",
    "median_translation_m": 0.2,
    "median_rotation_deg": 8.0,
    "mean_translation_m": 0.3,
    "mean_rotation_deg": 9.0,
    "accuracy": {},
    "frames": 5,
    "checkpoint_epoch": 2,
    "selected_on": "end of schedule",
}


def test_run_recipe_with_its_own_run_and_markdown(tmp_path, monkeypatch, capsys):
    plotted = []
    monkeypatch.setattr(recipe, "_bar_plot", lambda path, title, s: plotted.append((path, title)))
    seen = {}

    def run(config, variants):
        seen["config"], seen["variants"] = config, variants
        return [SUMMARY | {"variant": variants[0].label}]

    md = run_recipe(
        "Doc line.\n\nMore.",
        "cmp",
        "A title",
        lambda c: [Variant("x")],
        argv=["--out", str(tmp_path), "--epochs", "2"],
        run=run,
        markdown=lambda s: f"{len(s)} rows\n",
    )
    assert md == tmp_path / "cmp.md"
    assert md.read_text() == "1 rows\n"
    assert seen["config"].epochs == 2 and seen["config"].out == tmp_path
    assert [v.label for v in seen["variants"]] == ["x"]
    assert plotted == [(tmp_path / "cmp.png", "A title")]
    out = capsys.readouterr().out
    assert "1 rows" in out and f"wrote {md} and {tmp_path / 'cmp.png'}" in out


def test_run_recipe_turns_library_errors_into_one_line(tmp_path, capsys):
    def run(config, variants):
        raise DataError("scene 'x': broken")

    with pytest.raises(SystemExit) as info:
        run_recipe("Doc.", "cmp", "t", lambda c: [], argv=["--out", str(tmp_path)], run=run)
    assert info.value.code == 1
    assert capsys.readouterr().err == "cmp: error: scene 'x': broken\n"
    assert not (tmp_path / "cmp.md").exists()


def test_seeds_must_be_positive(tmp_path):
    with pytest.raises(ValueError, match="seeds must be a positive integer"):
        RecipeConfig(out=tmp_path, seeds=0)
