"""One Slurm array task: a run trained by a ``hgloc train`` child process, then evaluated.

This module runs on the compute node, unpickled by submitit (``python -m
submitit.core._submit``), and imports submitit at once: only the ``slurm`` launcher
(:mod:`hgloc.experiments.slurm`) imports it.

Why a child process: submitit handles the time-limit signal (``USR2``, ``--signal``'s
``signal_delay_s`` before the limit) in the task's main thread, at any bytecode. The
training runs in a child instead, with ``USR2`` ignored, so that the handler can call
:meth:`RunTask.checkpoint`, which asks the child to stop the hgloc way (SIGTERM: finish the
step, write ``last.pt``, exit 75) and waits for it, then hands submitit the same run
resuming from that ``last.pt`` to requeue. A preemption's SIGTERM reaches the child
directly (Slurm signals every process of the step) and submitit's own handler ignores it
in the task. Any other failure of the child is the task's error: not requeued, its output
in the task's log.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import time

import submitit

from hgloc.atomic import atomic_write
from hgloc.errors import HglocError, Preempted
from hgloc.experiments.launch import Run, evaluate_one
from hgloc.training.command import train_argv
from hgloc.training.signals import EXIT_PREEMPTED, PARENT_ENV

__all__ = ["TASK_FILE", "RunTask"]

#: Written by rank 0 into the run folder when a task starts: job id, host, attempt.
TASK_FILE = "slurm-task.json"


def _ignore_usr2() -> None:  # the child's preexec: USR2 is the task's, not the training's
    signal.signal(signal.SIGUSR2, signal.SIG_IGN)


def _reaped(pid: int, timeout: float) -> bool:
    """Wait up to ``timeout`` s for child ``pid`` to exit; return whether it did.

    ``os.waitpid``, not ``Popen.wait``: this runs in a signal handler that may have
    interrupted the task's own ``Popen.poll``, whose lock it would wait for in vain.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if os.waitpid(pid, os.WNOHANG)[0] == pid:
                return True
        except ChildProcessError:  # reaped already
            return True
        time.sleep(0.05)
    return False


class RunTask(submitit.helpers.Checkpointable):
    """The callable submitit pickles for one array task: train ``run``, evaluate it on rank 0.

    Args:
        run: the run (its ``train`` as :func:`~hgloc.training.command.train_argv` writes it).
        stop_wait_s: how long :meth:`checkpoint` waits for the training to write ``last.pt``
            (under ``signal_delay_s``).
        requeue_wait_s: after the training stopped by a signal that did not reach the task
            (a preemption), how long to wait for Slurm's requeue before failing.
    """

    def __init__(self, run: Run, stop_wait_s: float = 100.0, requeue_wait_s: float = 60.0):
        self.run, self.stop_wait_s, self.requeue_wait_s = run, stop_wait_s, requeue_wait_s
        self.attempt = 1
        self._child: subprocess.Popen | None = None

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_child": None}

    def __call__(self) -> dict:
        """Train (unless ``final.pt`` exists) and evaluate; return the summary (``{}`` off rank 0)."""
        env = submitit.JobEnvironment()
        run, main = self.run, env.global_rank == 0
        if main:
            info = {"job_id": env.job_id, "host": socket.gethostname(), "pid": os.getpid(),
                    "attempt": self.attempt,
                    "tasks": env.num_tasks, "started": time.time()}  # fmt: skip
            run.folder.mkdir(parents=True, exist_ok=True)
            text = json.dumps(info) + "\n"
            atomic_write(run.folder / TASK_FILE, lambda p: p.write_text(text))
        if not (run.folder / "final.pt").exists():
            rc = self._train(env.num_tasks)
            if rc == EXIT_PREEMPTED:
                time.sleep(self.requeue_wait_s)  # Slurm requeues (or checkpoint() runs)
                raise Preempted(f"{run.name}: stopped by a signal after writing last.pt; "
                                "rerun the recipe to resubmit it (it resumes)")  # fmt: skip
            if rc != 0:
                raise HglocError(f"{run.name}: hgloc train failed with exit code {rc} (its "
                                 "output is above in this log)")  # fmt: skip
        if main and run.evaluate:
            return evaluate_one(run)
        return {}

    def _train(self, ntasks: int) -> int:
        """Run the training as a child process of this task; return its exit code."""
        env = {**os.environ, "PYTHONUNBUFFERED": "1", PARENT_ENV: str(os.getpid())}
        if ntasks > 1:  # the ranks of hgloc's DDP, one per task, the rendezvous from Slurm
            dist = submitit.helpers.TorchDistributedEnvironment().export(
                set_cuda_visible_devices=False
            )
            env.update(MASTER_ADDR=dist.master_addr, MASTER_PORT=str(dist.master_port),
                       RANK=str(dist.rank), WORLD_SIZE=str(dist.world_size),
                       LOCAL_RANK=str(dist.local_rank),
                       LOCAL_WORLD_SIZE=str(dist.local_world_size))  # fmt: skip
        train = dataclasses.replace(self.run.train, progress="off")
        argv = [sys.executable, "-m", "hgloc", "train", *train_argv(train)]
        print(f"[{self.run.name}] attempt {self.attempt}: {' '.join(argv)}", flush=True)
        self._child = subprocess.Popen(argv, env=env, preexec_fn=_ignore_usr2)
        # Polled, not wait()ed: submitit's signal handler (checkpoint) reaps the child itself.
        while self._child.poll() is None:
            time.sleep(0.2)
        return self._child.returncode

    def checkpoint(self, *args, **kwargs) -> submitit.helpers.DelayedSubmission:
        """Stop the training (it writes ``last.pt``); return the run resuming from it."""
        child = self._child
        if child is not None and child.returncode is None:
            child.send_signal(signal.SIGTERM)
            if not _reaped(child.pid, self.stop_wait_s):
                print(f"[{self.run.name}] the training did not stop in {self.stop_wait_s:.0f} s; "
                      "requeued from the previous last.pt", flush=True)  # fmt: skip
        again = RunTask(self.run.resumed(), self.stop_wait_s, self.requeue_wait_s)
        again.attempt = self.attempt + 1
        print(f"[{self.run.name}] requeued: attempt {again.attempt} resumes from last.pt",
              flush=True)  # fmt: skip
        return submitit.helpers.DelayedSubmission(again, *args, **kwargs)
