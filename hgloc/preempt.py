"""Stopping without losing work: stop signals, resumable exits, the command that resumes.

**Preemption** (docs/training.md, "Preemption"): while :class:`StopSignals` is active (it
is, for the whole of :func:`hgloc.train.train`), the first SIGTERM or SIGINT only asks the
run to stop: the trainer finishes the current step, writes a resumable ``last.pt`` and
raises :class:`~hgloc.errors.Preempted` (exit code :data:`EXIT_PREEMPTED`, 75 =
``EX_TEMPFAIL``, so that a scheduler requeues the job), whose message is the exact
``hgloc train ... --resume`` command (:func:`resume_command`). A second signal exits at
once with ``128 + signal`` after removing this process's temporary files: files are only
ever renamed into place complete (:func:`hgloc.files.atomic_write`), so the previous
``last.pt`` is what remains. Under torchrun the ranks agree on the step to stop at
(:func:`agreed`, a one-value all-reduce every few steps).

**Concurrent trainings** (``recipes/*.py --jobs N``) are run by :mod:`hgloc.jobs`; this
module gives it the command of each child, :func:`train_argv` of its
:class:`~hgloc.train.TrainConfig` (checked to parse back into the same configuration), and
:data:`PARENT_ENV`, with which a child whose parent dies gets a SIGTERM (Linux:
``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path

from hgloc.cliargs import parse_size
from hgloc.errors import Preempted

__all__ = [
    "EXIT_PREEMPTED",
    "StopSignals",
    "agreed",
    "ignore_stop_signals",
    "remove_own_temps",
    "resume_command",
    "train_argv",
]

#: Exit code of a run stopped by a signal after writing its ``last.pt`` (``EX_TEMPFAIL``).
EXIT_PREEMPTED = Preempted.exit_code

#: The signals that ask a run to stop.
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)

#: Set by :func:`hgloc.jobs.run_jobs` for its children: the parent's pid. A child's
#: :class:`StopSignals` then asks the kernel for a SIGTERM when the parent dies (Linux), so
#: no training outlives its recipe (it stops as on any SIGTERM: last.pt, exit 75).
PARENT_ENV = "HGLOC_STOP_WITH_PARENT"


def _stop_with_parent() -> bool:
    """Follow :data:`PARENT_ENV`'s process; return False when it is gone already."""
    parent = os.environ.get(PARENT_ENV)
    if not parent:
        return True
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            PR_SET_PDEATHSIG = 1
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))
        except (OSError, AttributeError):
            pass
    return os.getppid() == int(parent)


def _say(text: str) -> None:
    # os.write, not print: a signal handler may run while the main thread is inside print.
    try:
        os.write(2, text.encode())
    except OSError:
        pass


class StopSignals:
    """A context manager: while active, SIGTERM/SIGINT set :attr:`signum` instead of killing.

    The first signal is only recorded (the code polls :attr:`requested` at safe points); a
    second one calls ``on_second`` (e.g. :func:`remove_own_temps`) and exits the process at
    once with ``128 + signum``. Handlers are installed only in the main thread (Python
    allows no other); elsewhere the context does nothing. The previous handlers are
    restored on exit.
    """

    def __init__(self, on_second: Callable[[], None] | None = None, what: str = "training"):
        self.on_second = on_second
        self.what = what
        self.signum: int | None = None
        self._old: dict = {}

    @property
    def requested(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else "a signal"

    def _handle(self, signum, frame) -> None:
        name = signal.Signals(signum).name
        if self.signum is None:
            self.signum = signum
            _say(
                f"hgloc: {name}: stopping {self.what} after the current step and writing "
                f"last.pt ({name} again stops at once)\n"
            )
            return
        _say(f"hgloc: second {name}: stopping at once; the last complete last.pt is kept\n")
        try:
            if self.on_second is not None:
                self.on_second()
        finally:
            os._exit(128 + signum)

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for s in STOP_SIGNALS:
                self._old[s] = signal.signal(s, self._handle)
            if not _stop_with_parent():  # a --jobs child whose recipe died before it started
                self.signum = signal.SIGTERM
        return self

    def __exit__(self, *exc) -> None:
        for s, handler in self._old.items():
            signal.signal(s, handler)
        self._old.clear()


def remove_own_temps(folder) -> None:
    """Remove this process's temporary files in ``folder`` (``.<name>.tmp-<pid><suffix>``)."""
    try:
        for p in Path(folder).glob(f".*.tmp-{os.getpid()}*"):
            p.unlink(missing_ok=True)
    except OSError:
        pass


def ignore_stop_signals(worker_id: int = 0) -> None:
    """DataLoader ``worker_init_fn``: workers leave SIGTERM/SIGINT to the training process.

    A terminal's Ctrl-C and a scheduler's SIGTERM reach every process of the job; a worker
    that died of it would break the step the trainer is finishing. Workers still exit when
    the trainer does (DataLoader's watchdog).
    """
    for s in STOP_SIGNALS:
        signal.signal(s, signal.SIG_IGN)


def agreed(stop: StopSignals, d, device) -> bool:
    """Return whether any rank was asked to stop (a collective under torchrun: all call it)."""
    if d.world <= 1:
        return stop.requested
    import torch
    import torch.distributed as dist

    flag = torch.tensor([1.0 if stop.requested else 0.0], device=device)
    dist.all_reduce(flag, op=dist.ReduceOp.MAX)
    return bool(flag.item())


# -- the command line of a configuration ---------------------------------------------------


def _text(value) -> str:
    if value is None:
        return "none"
    if isinstance(value, (list, tuple)):
        return ",".join(_text(v) for v in value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _flags(cls, values: dict) -> list[str]:
    """The flags that make ``hgloc train``'s parser produce ``values`` for ``cls``'s fields."""
    argv = []
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if not meta.get("cli", False) or f.name not in values:
            continue
        value = values[f.name]
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = dataclasses.MISSING
        if default is not dataclasses.MISSING and _norm(value) == _norm(default):
            continue
        name = f.name.replace("_", "-")
        if isinstance(default, bool):
            argv.append(meta["flag"] or (f"--no-{name}" if default else f"--{name}"))
        elif meta["parse"] is parse_size:
            argv += [meta["flag"] or f"--{name}", "x".join(str(v) for v in value)]
        else:
            argv += [meta["flag"] or f"--{name}", _text(value)]
    return argv


def _norm(value):
    if isinstance(value, (list, tuple)):
        return tuple(_norm(v) for v in value)
    if isinstance(value, dict):
        return {k: _norm(v) for k, v in value.items()}
    if isinstance(value, Path):
        return str(value)
    return value


def _comparable(config) -> dict:
    values = _norm(dataclasses.asdict(config))
    weights = values.get("encoder_weights")
    if weights is None or str(weights).lower() == "none":
        values["encoder_weights"] = None  # "none" on the command line is None in Python
    return values


def train_argv(config) -> list[str]:
    """Return the ``hgloc train`` arguments that rebuild ``config`` (a TrainConfig) exactly.

    Every setting that differs from its default becomes a flag, the model options become
    the model-override flags (``--head``, ``--hidden``, ...). The result is parsed back with
    ``hgloc train``'s own options and compared with ``config``.

    Raises:
        ValueError: a setting has no flag (a model option the command line does not take,
            or one only the Python API sets).
    """
    from hgloc.cliargs import add_options, from_args
    from hgloc.models.options import ModelOverrides
    from hgloc.train import TrainConfig

    values = dataclasses.asdict(config)
    options = dict(values.pop("model_options") or {})
    known = {f.name for f in dataclasses.fields(ModelOverrides)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"model option(s) {', '.join(unknown)} have no 'hgloc train' flag")
    argv = _flags(TrainConfig, values) + _flags(ModelOverrides, options)
    parser = argparse.ArgumentParser(add_help=False)
    add_options(parser, TrainConfig)
    add_options(parser, ModelOverrides)
    args = parser.parse_args(argv)
    back = from_args(TrainConfig, args, model_options=from_args(ModelOverrides, args).as_options())
    mine, theirs = _comparable(config), _comparable(back)
    differ = sorted(k for k in mine if mine[k] != theirs.get(k))
    if differ:
        raise ValueError(f"setting(s) {', '.join(differ)} cannot be given on the command line")
    return argv


def resume_command(config, world: int = 1) -> str:
    """Return the shell command that continues ``config``'s run from its ``last.pt``."""
    cfg = dataclasses.replace(config, resume=True, overwrite=False)
    try:
        argv = train_argv(cfg)
    except ValueError:  # settings only the Python API knows: say what to do instead
        return f"train() with the same TrainConfig and resume=True (out={config.out})"
    if world > 1:
        local = int(os.environ.get("LOCAL_WORLD_SIZE", world))
        launch = (
            f"torchrun --nproc-per-node {world}"
            if local == world
            else f"torchrun <the same --nnodes/--rdzv-* flags> --nproc-per-node {local}"
        )
        return f"{launch} -m hgloc train {shlex.join(argv)}"
    return shlex.join(["hgloc", "train", *argv])
