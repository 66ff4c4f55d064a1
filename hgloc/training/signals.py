"""Stopping without losing work: stop signals and resumable exits.

**Preemption** (docs/training.md, "Preemption"): while :class:`StopSignals` is active (it
is, for the whole of :func:`hgloc.training.train.train`), the first SIGTERM or SIGINT only asks the
run to stop: the trainer finishes the current step, writes a resumable ``last.pt`` and
raises :class:`~hgloc.core.errors.Preempted` (exit code :data:`EXIT_PREEMPTED`, 75 =
``EX_TEMPFAIL``, so that a scheduler requeues the job), whose message is the exact
``hgloc train ... --resume`` command (:func:`hgloc.training.command.resume_command`). A second signal exits at
once with ``128 + signal`` after removing this process's temporary files: files are only
ever renamed into place complete (:func:`hgloc.core.atomic.atomic_write`), so the previous
``last.pt`` is what remains. Under torchrun the ranks agree on the step to stop at
(:func:`hgloc.training.distributed.agreed`, a one-value all-reduce every few steps).

**Concurrent trainings** (``recipes/*.py --jobs N``) are run by :mod:`hgloc.experiments.jobs`; this
module gives it :data:`PARENT_ENV`, with which a child whose parent dies gets a SIGTERM (Linux:
``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path

from hgloc.core.errors import Preempted

__all__ = [
    "EXIT_PREEMPTED",
    "StopSignals",
    "ignore_stop_signals",
    "remove_own_temps",
]

#: Exit code of a run stopped by a signal after writing its ``last.pt`` (``EX_TEMPFAIL``).
EXIT_PREEMPTED = Preempted.exit_code

#: The signals that ask a run to stop.
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)

#: Set by :func:`hgloc.experiments.jobs.run_jobs` for its children: the parent's pid. A child's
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
        """Set up the context; no handler is installed before it is entered.

        Args:
            on_second: called on a second signal, just before the process exits (cleanup
                that must not wait); None: nothing.
            what: what is being stopped, for the message printed on the first signal.
        """
        self.on_second = on_second
        self.what = what
        self.signum: int | None = None
        self._old: dict = {}

    @property
    def requested(self) -> bool:
        """Whether a stop signal was received (or the ``--jobs`` parent was gone already)."""
        return self.signum is not None

    @property
    def name(self) -> str:
        """The name of the signal received (``SIGTERM``), or ``"a signal"`` before any."""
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
        """Install the handlers (in the main thread only) and return the context."""
        if threading.current_thread() is threading.main_thread():
            for s in STOP_SIGNALS:
                self._old[s] = signal.signal(s, self._handle)
            if not _stop_with_parent():  # a --jobs child whose recipe died before it started
                self.signum = signal.SIGTERM
        return self

    def __exit__(self, *exc) -> None:
        """Restore the previous handlers; exceptions propagate."""
        for s, handler in self._old.items():
            signal.signal(s, handler)
        self._old.clear()


def remove_own_temps(folder) -> None:
    """Remove this process's temporary files in ``folder`` (``.<name>.tmp-<pid><suffix>``).

    Errors are ignored: it runs in a signal handler, just before the process exits.

    Args:
        folder: the folder whose temporary files are removed (not its subfolders).
    """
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

    Args:
        worker_id: the DataLoader worker's index (passed by the DataLoader; not used).
    """
    for s in STOP_SIGNALS:
        signal.signal(s, signal.SIG_IGN)
