"""Launchers: where a recipe's trainings run. One abstraction for every recipe and the grid.

A :class:`~hgloc.experiments.runs.Run` is a training plus its evaluation. :func:`launch` takes the runs
that are not finished and returns what they give (the summary of each evaluated run, ``{}``
for a training-only run), by a launcher (``--launcher``), one of :data:`LAUNCHERS`:

- ``serial`` (the default): one after the other in this process;
- ``local``: as child processes, ``--jobs N`` at once, one GPU each
  (:mod:`hgloc.experiments.jobs`; ``--jobs N`` with N > 1 alone means ``local``);
- ``slurm``: one Slurm job array through submitit (:mod:`hgloc.experiments.slurm`), whose
  runs finish later: :exc:`~hgloc.experiments.runs.RunsPending` says what was submitted and
  how to collect it.

Nothing below ``hgloc.experiments`` knows about Slurm; submitit is imported only by the
``slurm`` launcher (``pip install "hgloc[cluster]"``). Another launcher is one function and
one :func:`register_launcher` (docs/extending.md); a module named in ``HGLOC_PLUGINS``
registers it for the command line.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from hgloc.core.errors import HglocError
from hgloc.core.lazy import load_plugins
from hgloc.core.options import option
from hgloc.core.registry import register
from hgloc.experiments.jobs import train_jobs, visible_gpus
from hgloc.experiments.runs import Run, RunsPending, evaluate_one, train_one
from hgloc.experiments.slurm import launch_slurm
from hgloc.training.config import TrainConfig

__all__ = [
    "LAUNCHERS",
    "Launcher",
    "LaunchOptions",
    "launch",
    "launch_train",
    "launcher_name",
    "register_launcher",
]

#: A launcher: ``(options, runs, out, recipe) -> {run folder: summary}`` (``{}`` for a
#: training-only run), as :func:`launch` documents its arguments.
Launcher = Callable[..., dict]
#: The registered launchers by name, in registration order: the ``--launcher`` choices (a
#: live mapping: a launcher registered later is a choice too).
LAUNCHERS: dict[str, Launcher] = {}


def register_launcher(name: str, launcher: Launcher, *, replace: bool = False) -> Launcher:
    """Register ``launcher`` as ``--launcher NAME``; return it.

    Args:
        name: the ``--launcher`` value (lowercase letters, digits, ``-`` and ``_``).
        launcher: ``launcher(options, runs, out, recipe)``: trains (and evaluates) the runs
            that are not finished and returns ``{run.folder: summary}``; it may raise
            :exc:`~hgloc.experiments.runs.RunsPending` for runs that finish later.
        replace: allow replacing a registered launcher of that name.

    Raises:
        ValueError: a bad name, a name taken (without ``replace``), or a launcher that is
            not callable.
    """
    return register(LAUNCHERS, "launcher", name, launcher, replace=replace)


def _key_value(text: str) -> str:
    if "=" not in text or not text.split("=", 1)[0].strip():
        raise ValueError(f"--slurm-extra {text!r}: expected KEY=VALUE (an sbatch option)")
    return text


@dataclass(frozen=True, kw_only=True)
class LaunchOptions:
    """Where trainings run: ``--launcher`` and the Slurm job array's resources.

    Shared by every recipe (:class:`~hgloc.experiments.recipe.RecipeConfig` derives from
    it) and by ``hgloc train --launcher slurm``. docs/cluster.md explains each option.
    """

    launcher: str = option(
        "serial",
        choices=LAUNCHERS,
        help="serial: in this process, one run after the other; local: child processes, "
        "--jobs at once; slurm: one Slurm job array through submitit (docs/cluster.md)",
    )
    slurm_partition: str | None = option(None, help="Slurm partition (default: the cluster's)")
    slurm_time: int = option(
        1440,
        help="time limit of each array task in minutes; a task that reaches it writes "
        "last.pt and is requeued, resuming exactly",
    )
    slurm_gpus_per_run: int = option(
        1, help="GPUs per run: one task per GPU on one node, the ranks of hgloc's DDP"
    )
    slurm_cpus_per_gpu: int = option(8, help="CPU cores per GPU (per task)")
    slurm_mem: float | None = option(None, help="memory per run in GB (default: the cluster's)")
    slurm_account: str | None = option(None, help="Slurm account to charge")
    slurm_qos: str | None = option(None, help="Slurm quality of service")
    slurm_constraint: str | None = option(None, help="Slurm node constraint (e.g. a100)")
    slurm_array_parallelism: int = option(256, help="array tasks running at once, at most")
    slurm_extra: tuple = option(
        (),
        parse=_key_value,
        nargs="+",
        metavar="KEY=VALUE",
        help="further sbatch options, e.g. mail-type=END exclude=node7",
    )
    dry_run: bool = option(
        False, help="with --launcher slurm: print the sbatch script and the runs; submit nothing"
    )
    wait: bool = option(
        False, help="with --launcher slurm: wait for the array to finish instead of returning"
    )

    def __post_init__(self):
        """Check the Slurm resources and ``slurm_extra``.

        Raises:
            ValueError: a count below 1, a memory that is not positive, or an extra option
                that is not ``KEY=VALUE``.
        """
        checks = {
            "--slurm-gpus-per-run": (self.slurm_gpus_per_run, "one task per GPU"),
            "--slurm-time": (self.slurm_time, "minutes"),
            "--slurm-cpus-per-gpu": (self.slurm_cpus_per_gpu, "cores"),
            "--slurm-array-parallelism": (self.slurm_array_parallelism, "tasks"),
        }
        for flag, (value, unit) in checks.items():
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{flag} must be at least 1 ({unit}), got {value!r}")
        if self.slurm_mem is not None and not self.slurm_mem > 0:
            raise ValueError(f"--slurm-mem must be a positive number of GB, got {self.slurm_mem}")
        for pair in self.slurm_extra:
            _key_value(pair)


def launcher_name(options) -> str:
    """Return the launcher ``options`` ask for: ``--launcher``; ``--jobs N`` > 1 means local.

    Args:
        options: :class:`LaunchOptions`, or any object with ``launcher`` and ``jobs`` (both
            optional: ``serial`` and 1).
    """
    name = getattr(options, "launcher", "serial")
    return "local" if name == "serial" and getattr(options, "jobs", 1) > 1 else name


def _serial(options, runs: Sequence[Run], out: Path, recipe: str) -> dict[Path, dict]:
    """One run after the other in this process."""
    got = {}
    for run in runs:
        train_one(run)
        got[run.folder] = evaluate_one(run) if run.evaluate else {}
    return got


def _local(options, runs: Sequence[Run], out: Path, recipe: str) -> dict[Path, dict]:
    """Child processes, ``--jobs`` at once, one GPU each (:mod:`hgloc.experiments.jobs`)."""
    if not runs:
        return {}
    got = {run.folder: {} for run in runs if not run.evaluate}

    def evaluate_done(run: Run) -> None:
        if run.evaluate:
            got[run.folder] = evaluate_one(run)

    device = runs[0].train.device if runs else "cpu"
    gpus = [] if device == "cpu" else visible_gpus(getattr(options, "gpus", None))
    train_jobs(runs, max(1, getattr(options, "jobs", 1)), gpus, on_done=evaluate_done)
    for run in runs:  # a run whose final.pt was there already
        if run.evaluate and run.folder not in got:
            got[run.folder] = evaluate_one(run)
    return got


register_launcher("serial", _serial)
register_launcher("local", _local)
register_launcher("slurm", launch_slurm)


def launch(options, runs: Sequence[Run], out: Path, recipe: str) -> dict[Path, dict]:
    """Train (and evaluate) ``runs`` by the launcher ``options`` name; return their results.

    Args:
        options: :class:`LaunchOptions` (a recipe's config: also ``jobs``, ``gpus``,
            ``collect``).
        runs: the runs to do (finished ones are the caller's to skip).
        out: the recipe's output folder (the Slurm launcher's ``slurm/`` folder is there).
        recipe: the recipe's name (in the job name and ``slurm/jobs.json``).

    Returns:
        ``{run folder: summary}`` (``{}`` for a run without evaluation).

    Raises:
        RunsPending: with ``slurm``: the runs were submitted (or are queued, running, or
            failed); nothing of theirs to report yet.
        HglocError, Preempted: as :func:`train_one` and :func:`~hgloc.experiments.jobs.run_jobs`;
            HglocError also for a launcher name that is not registered.
    """
    name = "slurm" if getattr(options, "collect", False) else launcher_name(options)
    load_plugins()
    if name not in LAUNCHERS:
        raise HglocError(
            f"--launcher {name}: not a registered launcher; choose one of {', '.join(LAUNCHERS)}"
        )
    return LAUNCHERS[name](options, runs, out, recipe)


def launch_train(config: TrainConfig, options: LaunchOptions) -> int:
    """``hgloc train --launcher local|slurm``: the one run by that launcher; return its exit status.

    Args:
        config: the training (its ``out`` is the run folder and holds ``slurm/``).
        options: the launcher and its Slurm resources.

    Returns:
        0 once trained (or, with Slurm, submitted); :exc:`~hgloc.experiments.runs.RunsPending`'s
        exit code when a run failed.
    """
    run = Run(Path(config.out).name, config, evaluate=False)
    try:  # a single run's Slurm folder is RUN/slurm (no training ever removes it)
        launch(options, [run], Path(config.out), "train")
    except RunsPending as pending:
        print(pending)
        return pending.exit_code
    print(f"run: {config.out}")
    return 0
