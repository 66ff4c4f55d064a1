"""An array task's callable: checkpointable the way submitit recognises it, and resuming."""

from __future__ import annotations

import pickle

import pytest

from hgloc.experiments.runs import Run
from hgloc.experiments.slurm_task import RunTask
from hgloc.training.config import TrainConfig

submitit = pytest.importorskip("submitit")


def _task(tmp_path) -> RunTask:
    config = TrainConfig(data=str(tmp_path), scene="s", out=str(tmp_path / "r"), overwrite=True)
    return RunTask(Run("v/s", config), requeue_wait_s=5)


def test_checkpoint_requeues_the_run_resuming_from_its_last_pt(tmp_path, capsys):
    task = _task(tmp_path)
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "last.pt").write_bytes(b"")
    delayed = task.checkpoint()
    assert isinstance(delayed, submitit.helpers.DelayedSubmission)
    again = delayed.function
    assert isinstance(again, RunTask) and again.attempt == 2 and again.requeue_wait_s == 5
    assert again.run.train.resume and not again.run.train.overwrite
    assert "requeued: attempt 2 resumes from last.pt" in capsys.readouterr().out
    assert not task.run.train.resume  # the task itself is unchanged


def test_a_task_pickles_and_is_callable_with_a_checkpoint(tmp_path):
    task = pickle.loads(pickle.dumps(_task(tmp_path)))
    assert callable(task) and hasattr(task, "checkpoint")  # submitit's Checkpointable protocol
    assert task.run.folder == tmp_path / "r" and task.attempt == 1
