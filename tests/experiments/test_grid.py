"""The validation grid for beta: its values, its variants, the choice on validation scores."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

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


SCORES = {("a", 1.0): 0.4, ("a", 5.0): 0.1, ("a", 10.0): 0.3, ("b", 1.0): 0.2, ("b", 5.0): 0.2,
          ("b", 10.0): math.nan}  # fmt: skip


@pytest.fixture
def fake_training(monkeypatch):
    """train_variant and train_jobs replaced: a "run" writes the metrics and config of SCORES."""
    calls = {"train": [], "jobs": []}

    def train_variant(config, data, scene, variant, run):
        calls["train"].append((scene, variant, run))
        score = SCORES[scene, variant.train["beta"]]
        _metrics(run, [{"epoch": 1, "val": {"score": 9.0}}, {"epoch": 2, "val": {"score": score}}])
        (run / "config.json").write_text(json.dumps({"validation": {"frames": 4, "of": scene}}))
        return run

    def train_jobs(config, data, items):
        calls["jobs"].append(list(items))

    monkeypatch.setattr(grid_module, "train_variant", train_variant)
    monkeypatch.setattr(grid_module, "train_jobs", train_jobs)
    return calls


@pytest.mark.parametrize("jobs", [1, 2])
def test_train_grid_chooses_per_scene_on_validation(tmp_path, fake_training, jobs):
    config = SimpleNamespace(out=tmp_path, jobs=jobs)
    variants = grid_variants(SMOKE_GRID_BETAS)
    chosen = train_grid(config, tmp_path / "data", ["a", "b"], variants)
    assert list(chosen) == ["a", "b"]
    grid, best, variant = chosen["a"]
    assert [g["beta"] for g in grid] == [1.0, 5.0, 10.0]
    assert grid[1] == {"beta": 5.0, "val": {"score": 0.1},
                       "validation": {"frames": 4, "of": "a"}}  # fmt: skip
    assert best is grid[1] and variant is variants[1]
    # b: a tie between 1 and 5 (the first wins), 10 is NaN
    assert chosen["b"][1]["beta"] == 1.0 and chosen["b"][2] is variants[0]
    # each variant trained with --val auto into OUT/runs/val/<label>/<scene>
    expect = [(s, v.label, tmp_path / "runs" / "val" / v.label / s)
              for s in ("a", "b") for v in variants]  # fmt: skip
    trained = fake_training["train"]
    assert [(s, v.label, run) for s, v, run in trained] == expect
    assert all(v.train == {"beta": v_beta, "val": "auto"}
               for (_, v, _), v_beta in zip(trained, [1.0, 5.0, 10.0] * 2))  # fmt: skip
    # the returned variant has no held-out frames
    assert variant.train == {"beta": 5.0}
    if jobs == 1:
        assert fake_training["jobs"] == []
    else:
        (items,) = fake_training["jobs"]
        assert [(s, v.label, run) for s, v, run in items] == expect
        assert all(v.train["val"] == "auto" for _, v, _ in items)
