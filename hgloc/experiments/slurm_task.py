"""One Slurm array task: a run trained and evaluated in the task's process.

This module runs on the compute node, unpickled by submitit (``python -m
submitit.core._submit``); it imports submitit only when a task runs (the launchers import it
where submitit is not installed). :class:`RunTask` is checkpointable the way submitit
recognises it: a callable with a ``checkpoint`` method (``submitit.helpers.Checkpointable``'s
protocol).

The time limit: Slurm sends ``USR2`` ``signal_delay_s`` before it (``--signal``), and
submitit's handler would checkpoint and requeue at once, at any bytecode of a training
step. The task replaces that handler for the training: ``USR2`` becomes hgloc's own stop
request (a SIGTERM to itself: the trainer finishes the step, writes ``last.pt`` and raises
:class:`~hgloc.core.errors.Preempted`), and only then submitit's handler runs, which calls
:meth:`RunTask.checkpoint` (the same run, resuming from that ``last.pt``) and requeues the
task. A preemption's SIGTERM reaches the trainer directly; the task then waits for the
requeue. Any other failure is the task's error: not requeued, its traceback in the log.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import time

from hgloc.core.atomic import atomic_write
from hgloc.core.errors import Preempted
from hgloc.experiments.runs import Run, evaluate_one
from hgloc.training.command import train_argv
from hgloc.training.train import train

__all__ = ["TASK_FILE", "RunTask"]

#: Written by rank 0 into the run folder when a task starts: job id, host, attempt.
TASK_FILE = "slurm-task.json"


class RunTask:
    """The callable submitit pickles for one array task: train ``run``, evaluate it on rank 0."""

    def __init__(self, run: Run, requeue_wait_s: float = 60.0):
        """Build the task of ``run``'s first attempt.

        Args:
            run: the run.
            requeue_wait_s: after the training stopped by a signal that was not the time
                limit's (a preemption), how long to wait for Slurm's requeue (or a ``USR2``)
                before failing, seconds.
        """
        self.run, self.requeue_wait_s = run, requeue_wait_s
        self.attempt = 1

    def __call__(self) -> dict:
        """Train (unless ``final.pt`` exists) and evaluate; return the summary (``{}`` off rank 0).

        Raises:
            Preempted: stopped by a signal that was not the time limit's, and not requeued
                within ``requeue_wait_s``.
        """
        import submitit

        env = submitit.JobEnvironment()
        run, main = self.run, env.global_rank == 0
        if main:
            info = {
                "job_id": env.job_id,
                "host": socket.gethostname(),
                "pid": os.getpid(),
                "attempt": self.attempt,
                "tasks": env.num_tasks,
                "started": time.time(),
            }
            run.folder.mkdir(parents=True, exist_ok=True)
            text = json.dumps(info) + "\n"
            atomic_write(run.folder / TASK_FILE, lambda p: p.write_text(text))
        if env.num_tasks > 1:  # the ranks of hgloc's DDP, one per task, the rendezvous from Slurm
            submitit.helpers.TorchDistributedEnvironment().export(set_cuda_visible_devices=False)
        if not (run.folder / "final.pt").exists():
            argv = " ".join(train_argv(run.train))
            print(f"[{run.name}] attempt {self.attempt}: hgloc train {argv}", flush=True)
            self._train()
        if main and run.evaluate:
            return evaluate_one(run)
        return {}

    def _train(self) -> None:
        """Train with ``USR2`` as hgloc's stop request; at the time limit, requeue after last.pt."""
        requeue = signal.getsignal(signal.SIGUSR2)  # submitit's: checkpoint() and requeue
        me, limit = os.getpid(), []

        def on_usr2(signum, frame):  # forked DataLoader workers inherit it: only the task acts
            if os.getpid() == me:
                limit.append(signum)
                os.kill(me, signal.SIGTERM)  # the trainer: finish the step, last.pt, Preempted

        signal.signal(signal.SIGUSR2, on_usr2)
        try:
            train(self.run.train)
        except Preempted:
            deadline = time.monotonic() + self.requeue_wait_s
            while not limit and time.monotonic() < deadline:
                time.sleep(0.2)  # a preemption: Slurm requeues the job, or sends USR2
            if not limit or not callable(requeue):
                raise Preempted(
                    f"{self.run.name}: stopped by a signal after writing last.pt; "
                    "rerun the recipe to resubmit it (it resumes)"
                ) from None
            requeue(limit[0], None)  # checkpoint(), requeue, exit
        finally:
            signal.signal(signal.SIGUSR2, requeue)

    def checkpoint(self, *args, **kwargs):
        """Return the run resuming from its ``last.pt``, for submitit to requeue.

        The result is a ``submitit.helpers.DelayedSubmission`` of a new task whose attempt
        number is one higher.

        Args:
            *args: the task's call arguments as submitit passes them (none: the task takes
                none); passed on to the resubmitted task.
            **kwargs: likewise.
        """
        import submitit

        again = RunTask(self.run.resumed(), self.requeue_wait_s)
        again.attempt = self.attempt + 1
        print(
            f"[{self.run.name}] requeued: attempt {again.attempt} resumes from last.pt", flush=True
        )
        return submitit.helpers.DelayedSubmission(again, *args, **kwargs)
