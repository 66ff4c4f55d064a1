"""A recipe's unit of work, whichever launcher does it (:mod:`hgloc.experiments.launch`).

A :class:`Run` is a :class:`~hgloc.training.config.TrainConfig` plus its evaluation (of its
``final.pt`` on the scene's test split, into ``RUN/eval``); :func:`train_one` and
:func:`evaluate_one` do them in this process (the ``serial`` launcher, the Slurm tasks).
:exc:`RunsPending` is how a launcher whose runs finish later (``slurm``) says so.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hgloc.core.errors import HglocError, Preempted
from hgloc.evaluation.evaluate import EvalConfig, evaluate
from hgloc.training.config import TrainConfig
from hgloc.training.train import train

__all__ = ["Run", "RunsPending", "evaluate_one", "train_one"]


@dataclass(frozen=True)
class Run:
    """One training and its evaluation.

    Attributes:
        name: how messages name it (``<variant>/<scene>[/seed-K]``, its folder under ``runs/``).
        train: the training (its ``out`` is the run folder).
        evaluate: evaluate ``final.pt`` on the test split into ``RUN/eval`` after training.
        eval_device: the evaluation's device.
    """

    name: str
    train: TrainConfig
    evaluate: bool = True
    eval_device: str = "auto"

    @property
    def folder(self) -> Path:
        """The run folder (``train.out``)."""
        return Path(self.train.out)

    def done(self) -> bool:
        """Whether nothing is left to do: ``eval/summary.json`` (or ``final.pt``) exists."""
        return (self.folder / ("eval/summary.json" if self.evaluate else "final.pt")).exists()

    def resumed(self) -> Run:
        """Return this run continuing from its ``last.pt`` (a requeued task's run)."""
        if not (self.folder / "last.pt").exists():
            return self
        return dataclasses.replace(
            self, train=dataclasses.replace(self.train, resume=True, overwrite=False)
        )


class RunsPending(HglocError):
    """Runs were submitted (or are still queued or running): their results come later.

    ``summaries`` are the runs finished so far (``--collect`` reports them); the message
    says what is pending and how to collect it. ``failed`` is True when a run failed.
    """

    exit_code = 0

    def __init__(self, message: str, summaries: Sequence[dict] = (), failed: bool = False):
        """Build the exception.

        Args:
            message: what is pending and how to collect it.
            summaries: the evaluation summaries of the runs finished so far.
            failed: a run failed (the exit code is then 1, else 0).
        """
        super().__init__(message)
        self.summaries, self.failed = list(summaries), failed
        if failed:
            self.exit_code = 1


def train_one(run: Run) -> Path:
    """Train ``run`` in this process unless its ``final.pt`` exists; return its folder.

    Args:
        run: the run to train (its ``train`` configuration).

    Raises:
        Preempted: a signal stopped it after ``last.pt``; rerunning the recipe resumes it.
    """
    if (run.folder / "final.pt").exists():
        return run.folder
    print(f"train {run.name} -> {run.folder}", flush=True)
    try:
        return train(run.train)
    except Preempted as err:
        raise Preempted(f"{err}\n(or rerun this recipe: it resumes every unfinished run)") from None


def evaluate_one(run: Run) -> dict:
    """Evaluate ``run``'s ``final.pt`` on its scene's test split into ``RUN/eval``.

    Args:
        run: a trained run (its data, scene and evaluation device).

    Returns:
        The summary (:func:`hgloc.evaluation.evaluate.evaluate`'s).
    """
    return evaluate(
        EvalConfig(
            checkpoint=run.folder / "final.pt",
            data=Path(run.train.data),
            scene=run.train.scene,
            out=run.folder / "eval",
            device=run.eval_device,
            progress="off",
        )
    )
