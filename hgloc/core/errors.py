"""Exceptions that carry a user-facing message; the CLI prints it and exits with ``exit_code``.

The exit code is 1 unless a class says otherwise; the codes are listed in
docs/troubleshooting.md.
"""

from __future__ import annotations


class HglocError(Exception):
    """An error whose message names the file or object at fault and what is wrong with it."""

    exit_code = 1


class DataError(HglocError, ValueError):
    """Bad or missing input data: a 7-Scenes tree, a shard, a manifest, an image."""


class CheckpointError(HglocError, ValueError):
    """A checkpoint that is missing, corrupt, or does not match what was asked for."""


class DivergenceError(HglocError):
    """Training met a non-finite loss, gradient or weight; no checkpoint holds such weights."""

    exit_code = 3


class DiskFullError(HglocError):
    """A write failed for want of space (ENOSPC) or quota (EDQUOT); nothing was replaced."""


class WriteError(HglocError, OSError):
    """A write failed for another reason than space; nothing was replaced.

    No such folder, no permission, a read-only or pseudo file system (``/proc``): the message
    names the file and the reason. An ``OSError`` too, for callers that catch one.
    """


class FolderBusyError(HglocError):
    """An output folder is locked by another running process (``hgloc.core.locks.folder_lock``)."""


class Preempted(HglocError):
    """Training stopped by SIGTERM/SIGINT after writing a resumable ``last.pt``.

    Exit code 75 (``EX_TEMPFAIL`` of sysexits.h: try again later), so that schedulers
    requeue the job; the message is the command that resumes the run.
    """

    exit_code = 75
