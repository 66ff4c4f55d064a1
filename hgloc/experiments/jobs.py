"""Several training runs at once, one GPU each: a bounded job queue over subprocesses.

``recipes/*.py --jobs N``: :func:`run_jobs` runs child processes, up to N at once, each on
its own GPU round-robin (``CUDA_VISIBLE_DEVICES``; several share one when N exceeds them),
with each child's output in a log file of its run folder and one prefixed line per event
on the parent's terminal. A stop signal to the parent is passed to every child once (each
writes its ``last.pt``), and a child whose parent dies gets a SIGTERM (Linux:
``PR_SET_PDEATHSIG``, see :data:`hgloc.training.signals.PARENT_ENV`). :func:`train_jobs` is the
recipes' use of it; the command of each child is :func:`hgloc.training.command.train_argv` of its
:class:`~hgloc.training.train.TrainConfig`, checked to parse back into the same configuration.
The ``local`` launcher (:mod:`hgloc.experiments.launch`) is its use by the recipes.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from hgloc.core.errors import HglocError, Preempted
from hgloc.training.command import train_argv
from hgloc.training.signals import EXIT_PREEMPTED, PARENT_ENV, StopSignals

__all__ = [
    "Job",
    "run_jobs",
    "train_jobs",
    "visible_gpus",
]


@dataclass
class Job:
    """One child process of :func:`run_jobs`: its name (for messages), command and log file."""

    name: str
    argv: list[str]
    log: Path
    env: dict = field(default_factory=dict)
    on_done: Callable[[], None] | None = None


def visible_gpus(gpus: str | None = None) -> list[str]:
    """Return the CUDA device ids children may use: ``--gpus``, else every visible one.

    The ids are those ``CUDA_VISIBLE_DEVICES`` takes (as this process sees them: the
    entries of its own ``CUDA_VISIBLE_DEVICES`` when that is set).

    Args:
        gpus: ``--gpus``: comma-separated CUDA device ids (indices or ``GPU-``/``MIG-``
            UUIDs), or None (every visible GPU; none when torch sees none).
    """
    if gpus:
        return [g.strip() for g in str(gpus).split(",") if g.strip()]
    mask = os.environ.get("CUDA_VISIBLE_DEVICES")
    if mask is not None:
        return [g.strip() for g in mask.split(",") if g.strip() and g.strip() != "-1"]
    try:
        import torch

        return [str(i) for i in range(torch.cuda.device_count())]
    except Exception:
        return []


def _tail(path: Path, lines: int = 15) -> list[str]:
    try:
        return path.read_text(errors="replace").splitlines()[-lines:]
    except OSError:
        return []


def _print(line: str) -> None:
    print(line, flush=True)


def run_jobs(
    jobs: Sequence[Job], max_jobs: int, gpus: Sequence[str] = (), say: Callable = _print
) -> None:
    """Run ``jobs`` as child processes, at most ``max_jobs`` at once; return when all ended.

    A child gets the GPU (of ``gpus``) with the fewest children on it as its only
    ``CUDA_VISIBLE_DEVICES`` (none set when ``gpus`` is empty), its own session (a
    terminal's Ctrl-C reaches the parent only, which passes it on once) and its output in
    ``job.log`` (appended). ``job.on_done()`` runs here when a child exits 0, while the
    others go on. After a failure no new child starts; the running ones finish.

    Args:
        jobs: the children to run, started in this order.
        max_jobs: children running at once, at least 1.
        gpus: CUDA device ids to spread the children over (several share one when there
            are more children than ids); empty: ``CUDA_VISIBLE_DEVICES`` is left as it is.
        say: prints one line of progress (started, finished, failed, the failed log's end).

    Raises:
        Preempted: a stop signal reached this process or a child; every child that was
            running wrote its ``last.pt``: rerunning the same command resumes them.
        HglocError: a child failed (its exit code; the last lines of its log are shown).
    """
    if max_jobs < 1:
        raise HglocError(f"--jobs must be at least 1, got {max_jobs}")
    pool = _Pool(list(jobs), gpus, say)
    with StopSignals(on_second=pool.kill, what="the recipe's trainings") as stop:
        forwarded = False
        while pool.running or (pool.pending and not (stop.requested or pool.failed)):
            if stop.requested and not forwarded:
                forwarded = True
                pool.kill()  # each child: finish the step, write last.pt, exit 75
            while (
                pool.pending
                and len(pool.running) < max_jobs
                and not (stop.requested or pool.failed)
            ):
                pool.start(pool.pending.pop(0))
            finished = [p for p in pool.running if p.poll() is not None]
            for proc in finished:
                pool.finish(proc)
            if pool.running and not finished:
                time.sleep(0.1)
    pool.raise_outcome(stop)


class _Pool:
    """The state of :func:`run_jobs`: waiting jobs, running children, the GPUs' load, outcomes."""

    def __init__(self, pending: list[Job], gpus: Sequence[str], say: Callable):
        self.pending, self.gpus, self.say = pending, list(gpus), say
        self.running: dict[subprocess.Popen, tuple[Job, str | None, float, object]] = {}
        self.load = {g: 0 for g in self.gpus}
        self.failed: list[tuple[Job, int]] = []
        self.preempted: list[Job] = []

    def kill(self) -> None:
        """Send SIGTERM to every running child."""
        for proc in list(self.running):
            try:
                proc.send_signal(signal.SIGTERM)
            except OSError:
                pass

    def start(self, job: Job) -> None:
        """Start ``job`` on the least loaded GPU, its output appended to ``job.log``."""
        gpu = min(self.gpus, key=lambda g: self.load[g]) if self.gpus else None
        env = {**os.environ, "PYTHONUNBUFFERED": "1", PARENT_ENV: str(os.getpid()), **job.env}
        if gpu is not None:
            env["CUDA_VISIBLE_DEVICES"] = gpu
            self.load[gpu] += 1
        job.log.parent.mkdir(parents=True, exist_ok=True)
        log = open(job.log, "ab")
        proc = subprocess.Popen(
            job.argv,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
        )
        self.running[proc] = (job, gpu, time.perf_counter(), log)
        where = f"GPU {gpu}" if gpu is not None else "no GPU assigned"
        self.say(f"[{job.name}] started ({where}, pid {proc.pid}); output: {job.log}")

    def finish(self, proc: subprocess.Popen) -> None:
        """Record the outcome of the exited child ``proc`` (running ``on_done`` after success)."""
        job, gpu, t0, log = self.running.pop(proc)
        log.close()
        if gpu is not None:
            self.load[gpu] -= 1
        rc, took, say = proc.returncode, time.perf_counter() - t0, self.say
        if rc == 0:
            say(f"[{job.name}] finished in {took:.1f} s")
            if job.on_done is not None:
                try:
                    job.on_done()
                except HglocError as err:
                    say(f"[{job.name}] error: {err}")
                    self.failed.append((job, err.exit_code))
        elif rc == EXIT_PREEMPTED:
            say(f"[{job.name}] stopped after writing last.pt (exit {rc})")
            self.preempted.append(job)
        else:
            say(f"[{job.name}] failed with exit code {rc}; the end of {job.log}:")
            for line in _tail(job.log):
                say(f"[{job.name}]   {line}")
            self.failed.append((job, rc))

    def raise_outcome(self, stop) -> None:
        """Raise what ended the jobs early: a failure, else a stop signal (nothing when all ran)."""
        if self.failed:
            job, rc = self.failed[0]
            err = HglocError(
                f"{len(self.failed)} training(s) failed, first {job.name} (exit {rc}; see "
                f"{job.log})" + (f"; {len(self.pending)} not started" if self.pending else "")
            )
            err.exit_code = rc if rc > 0 else 1
            raise err
        if self.preempted or stop.requested:
            stopped = ", ".join(j.name for j in self.preempted) or "none was running"
            raise Preempted(
                f"stopped by {stop.name if stop.requested else 'a signal to the trainings'}; "
                f"stopped trainings (last.pt written): {stopped}. Rerun the same command to "
                "resume them"
            )


def train_jobs(runs, max_jobs: int, gpus: Sequence[str] = (), on_done: Callable | None = None):
    """Train ``runs`` as child processes, ``max_jobs`` at once: the ``local`` launcher.

    That is ``--jobs N``.

    Each child is ``python -m hgloc train`` with the run's configuration (``--progress off``),
    its output in ``RUN/train.log``. Runs with a ``final.pt`` are skipped. ``on_done(run)``
    runs in this process when a child succeeds (the recipes evaluate there while the other
    children train).

    Args:
        runs: the runs to train (:class:`~hgloc.experiments.launch.Run`).
        max_jobs: trainings at once.
        gpus: CUDA device ids to spread them over, as :func:`run_jobs`.
        on_done: called with the run when its training succeeded, or None.

    Raises:
        Preempted, HglocError: as :func:`run_jobs`.
    """
    jobs = []
    for run in runs:
        if (run.folder / "final.pt").exists():
            continue
        child = dataclasses.replace(run.train, progress="off")
        argv = [sys.executable, "-m", "hgloc", "train", *train_argv(child)]
        done = None if on_done is None else (lambda r=run: on_done(r))
        jobs.append(Job(run.name, argv, run.folder / "train.log", on_done=done))
    run_jobs(jobs, max_jobs, gpus)
