"""Exclusive folder locks: one process at a time writes an output folder (``.lock``, ``fcntl``)."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

from hgloc.core.atomic import disk_full_error, ensure_dir, is_disk_full
from hgloc.core.errors import FolderBusyError, HglocError

__all__ = ["LOCK_NAME", "folder_lock"]

#: File name of the lock :func:`folder_lock` holds in a folder.
LOCK_NAME = ".lock"
_HELD_LOCKS: set[int] = set()  # descriptors of the locks this process holds


def _close_locks_in_child() -> None:
    # A forked child (a decoding pool, DataLoader workers) must not keep the parent's lock
    # alive: if the parent is killed, orphaned children would otherwise hold it forever.
    for fd in _HELD_LOCKS:
        with contextlib.suppress(OSError):
            os.close(fd)
    _HELD_LOCKS.clear()


os.register_at_fork(after_in_child=_close_locks_in_child)


def _holder(fd: int) -> dict:
    """Return what the holder of the lock file ``fd`` recorded (``{}`` when unreadable)."""
    for _ in range(20):  # the holder writes right after locking: give it a moment
        try:
            data = os.pread(fd, 4096, 0)
            if data:
                return json.loads(data.decode())
        except (OSError, ValueError):
            pass
        time.sleep(0.025)
    return {}


def _acquire(folder: Path, lock: Path, doing: str, hint: str) -> int:
    """Return a descriptor of ``lock`` holding ``flock(LOCK_EX)`` on the file that is there."""
    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as err:
            if is_disk_full(err):
                raise disk_full_error(lock, err) from None
            raise HglocError(f"{lock}: cannot create the lock file ({err.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            info = _holder(fd)
            os.close(fd)
            who = f"pid {info.get('pid', '?')} on {info.get('host', '?')}"
            raise FolderBusyError(
                f"{folder} is being {doing} by another process ({who}); {hint}"
            ) from None
        except OSError as err:
            os.close(fd)
            raise HglocError(
                f"{lock}: cannot lock {folder} ({err.strerror}): its file system does not "
                "support file locks; use an output folder on a local disk"
            ) from None
        # The previous holder may have removed the file between our open and our lock: then
        # we hold a lock on a file nobody else will see, so start again on the new one.
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


@contextlib.contextmanager
def folder_lock(
    folder,
    *,
    doing: str = "prepared",
    hint: str = "wait for it or use another --out",
) -> Iterator[Path]:
    """Hold an exclusive lock on ``folder`` (created if missing) for the ``with`` block.

    The lock is ``flock(LOCK_EX | LOCK_NB)`` on ``folder/.lock``, which records the holder's
    pid and host; the OS releases it when the process ends, however it ends (``kill -9``
    included), and the file is removed on a normal exit. Yields the lock file's path.

    Args:
        folder: the output folder to lock; created (with its parents) if missing.
        doing: what the holder is doing to the folder, for the busy message ("is being
            <doing> by another process").
        hint: what the user can do about a busy folder, ending that message.

    Raises:
        FolderBusyError: another process holds it: "FOLDER is being <doing> by another
            process (pid N on HOST); <hint>".
        HglocError: the folder cannot be created, or its file system does not support locks.
    """
    folder = ensure_dir(folder)
    lock = folder / LOCK_NAME
    fd = _acquire(folder, lock, doing, hint)
    _HELD_LOCKS.add(fd)
    try:
        info = {"pid": os.getpid(), "host": socket.gethostname(), "since": time.time()}
        with contextlib.suppress(OSError):  # a full disk: the lock holds all the same
            os.ftruncate(fd, 0)
            os.pwrite(fd, json.dumps(info).encode(), 0)
        yield lock
    finally:
        _HELD_LOCKS.discard(fd)
        with contextlib.suppress(OSError):
            os.unlink(lock)  # while still holding it: see the samestat check above
        os.close(fd)
