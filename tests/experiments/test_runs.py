"""A run (a TrainConfig plus its evaluation): done, resumed, trained in process; RunsPending."""

from __future__ import annotations

import pytest

from hgloc.experiments import runs as runs_module
from hgloc.experiments.runs import Run, RunsPending, train_one
from hgloc.training.config import TrainConfig


def _run(tmp_path, evaluate=True, **train) -> Run:
    config = TrainConfig(
        data=str(tmp_path), scene="s", out=str(tmp_path / "r"), overwrite=True, **train
    )
    return Run("v/s", config, evaluate=evaluate)


def test_a_run_is_done_when_its_evaluation_or_training_only_its_final_pt_exists(tmp_path):
    evaluated, trained = _run(tmp_path), _run(tmp_path, evaluate=False)
    assert evaluated.folder == tmp_path / "r" and not evaluated.done() and not trained.done()
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "final.pt").write_bytes(b"")
    assert trained.done() and not evaluated.done()
    (tmp_path / "r" / "eval").mkdir()
    (tmp_path / "r" / "eval" / "summary.json").write_text("{}")
    assert evaluated.done()


def test_resumed_continues_from_last_pt_only_when_there_is_one(tmp_path):
    run = _run(tmp_path)
    assert run.resumed() is run  # nothing to resume: as it was (starting afresh)
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "last.pt").write_bytes(b"")
    again = run.resumed()
    assert again.train.resume and not again.train.overwrite and again.name == run.name


def test_train_one_skips_a_finished_run_and_names_the_run(tmp_path, monkeypatch, capsys):
    seen = []
    monkeypatch.setattr(runs_module, "train", lambda c: seen.append(c) or c.out)
    run = _run(tmp_path)
    assert train_one(run) == str(tmp_path / "r") and seen == [run.train]
    assert capsys.readouterr().out == f"train v/s -> {tmp_path / 'r'}\n"
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "final.pt").write_bytes(b"")
    assert train_one(run) == tmp_path / "r" and len(seen) == 1


def test_runs_pending_exit_code_says_whether_a_run_failed():
    assert RunsPending("queued").exit_code == 0
    failed = RunsPending("one failed", [{"scene": "s"}], failed=True)
    assert failed.exit_code == 1 and failed.summaries == [{"scene": "s"}]
    with pytest.raises(RunsPending, match="queued"):
        raise RunsPending("queued")
