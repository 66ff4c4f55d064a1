"""The validation grid for beta: its values, its variants, the choice on validation scores."""

from __future__ import annotations

import json
import math

import pytest

from hgloc.experiments import grid as grid_module
from hgloc.experiments.grid import (
    GRID_BETAS,
    SMOKE_GRID_BETAS,
    choose,
    end_of_schedule_validation,
    grid_variants,
    train_grid,
)
from hgloc.experiments.recipe import RecipeConfig
from hgloc.experiments.variants import Variant


def test_grid_values():
    assert GRID_BETAS == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0)
    assert all(isinstance(b, float) for b in GRID_BETAS)
    assert SMOKE_GRID_BETAS == (1.0, 5.0, 10.0)
    assert set(SMOKE_GRID_BETAS) <= set(GRID_BETAS)


def test_grid_variants_label_each_beta():
    variants = grid_variants([1, 2.5, 10.0])
    assert variants == [
        Variant("beta-1", "hourglasssum-pose", train={"beta": 1.0}),
        Variant("beta-2.5", "hourglasssum-pose", train={"beta": 2.5}),
        Variant("beta-10", "hourglasssum-pose", train={"beta": 10.0}),
    ]
    assert isinstance(variants[0].train["beta"], float)
    assert [v.model for v in grid_variants([3], model="hourglass-pose")] == ["hourglass-pose"]
    assert grid_variants([]) == []


def _entry(beta, score):
    return {"beta": beta, "val": {"score": score}}


def test_choose_takes_the_lowest_validation_score():
    grid = [_entry(1.0, 0.5), _entry(2.0, 0.2), _entry(3.0, 0.3)]
    assert choose(grid) is grid[1]


def test_choose_takes_the_first_on_ties():
    grid = [_entry(1.0, 0.4), _entry(2.0, 0.2), _entry(3.0, 0.2)]
    assert choose(grid)["beta"] == 2.0


def test_choose_skips_scores_that_are_not_finite():
    grid = [_entry(1.0, math.nan), _entry(2.0, -math.inf), _entry(3.0, 0.9), _entry(4.0, math.inf)]
    assert choose(grid)["beta"] == 3.0


@pytest.mark.parametrize("grid", [[], [_entry(1.0, math.nan), _entry(2.0, math.inf)]])
def test_choose_without_a_finite_score_exits(grid):
    with pytest.raises(SystemExit) as err:
        choose(grid)
    assert str(err.value) == "no beta reached a finite validation score"


def _metrics(run, records):
    run.mkdir(parents=True, exist_ok=True)
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))


def test_end_of_schedule_validation_is_the_last_epochs(tmp_path):
    _metrics(tmp_path, [{"epoch": 1, "val": {"score": 2.0}}, {"epoch": 2, "val": {"score": 1.5}}])
    assert end_of_schedule_validation(tmp_path) == {"score": 1.5}


def test_end_of_schedule_validation_without_a_val_record_exits(tmp_path):
    _metrics(tmp_path, [{"epoch": 1, "val": {"score": 2.0}}, {"epoch": 2, "loss": 0.3}])
    with pytest.raises(SystemExit) as err:
        end_of_schedule_validation(tmp_path)
    assert str(err.value) == f"{tmp_path}/metrics.jsonl: the last epoch has no validation record"


SCORES = {
    ("a", 1.0): 0.4,
    ("a", 5.0): 0.1,
    ("a", 10.0): 0.3,
    ("b", 1.0): 0.2,
    ("b", 5.0): 0.2,
    ("b", 10.0): math.nan,
}


@pytest.fixture
def fake_training(monkeypatch):
    """The launcher replaced: each launch is recorded, and its runs write the metrics and
    config of SCORES."""
    calls = []

    def launch(options, runs, out, recipe):
        calls.append(list(runs))
        for run in runs:
            score = SCORES[run.train.scene, run.train.beta]
            _metrics(
                run.folder,
                [{"epoch": 1, "val": {"score": 9.0}}, {"epoch": 2, "val": {"score": score}}],
            )
            (run.folder / "final.pt").write_bytes(b"")
            (run.folder / "config.json").write_text(
                json.dumps({"validation": {"frames": 4, "of": run.train.scene}})
            )
        return {run.folder: {} for run in runs}

    monkeypatch.setattr(grid_module, "launch", launch)
    return calls


def test_train_grid_chooses_per_scene_on_validation(tmp_path, fake_training):
    config = RecipeConfig(out=tmp_path, data=tmp_path / "data")
    variants = grid_variants(SMOKE_GRID_BETAS)
    chosen = train_grid(config, tmp_path / "data", ["a", "b"], variants)
    assert list(chosen) == ["a", "b"]
    grid, best, variant = chosen["a"]
    assert [g["beta"] for g in grid] == [1.0, 5.0, 10.0]
    assert grid[1] == {"beta": 5.0, "val": {"score": 0.1}, "validation": {"frames": 4, "of": "a"}}
    assert best is grid[1] and variant is variants[1]
    # b: a tie between 1 and 5 (the first wins), 10 is NaN
    assert chosen["b"][1]["beta"] == 1.0 and chosen["b"][2] is variants[0]
    # every variant of every scene in one launch, trained with --val auto into
    # OUT/runs/val/<label>/<scene>, without an evaluation
    (runs,) = fake_training
    expect = [
        (s, v.label, tmp_path / "runs" / "val" / v.label / s) for s in ("a", "b") for v in variants
    ]
    assert [(r.train.scene, r.name.split("/")[1], r.folder) for r in runs] == expect
    assert all(r.train.val == "auto" and not r.evaluate for r in runs)
    # the returned variant has no held-out frames
    assert variant.train == {"beta": 5.0}
    # finished runs are not launched again
    assert train_grid(config, tmp_path / "data", ["a", "b"], variants) == chosen
    assert fake_training[1] == []
