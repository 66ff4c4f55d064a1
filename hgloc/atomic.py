"""Files that are never half-written: atomic writes, output folders, stale temporary files,
full disks (folder locks are in :mod:`hgloc.locks`).

Every file hgloc writes goes through :func:`atomic_write`: the content is written to a
temporary sibling ``.<name>.tmp-<pid><suffix>`` and renamed over the target, so the target is
either the complete new file or untouched. A full disk (``ENOSPC``, or ``EDQUOT`` for a
quota) anywhere in the write or the rename ends in :class:`~hgloc.errors.DiskFullError`
("no space left on device: PATH ...") with the temporary file removed. Temporary files left
by a process that was killed are removed by the next writer of the folder
(:func:`remove_stale_temps`), never those of a process that is still running. An output
folder written by one process at a time is held with :func:`hgloc.locks.folder_lock`.
"""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import os
import re
from collections.abc import Callable
from pathlib import Path

from hgloc.errors import DiskFullError, HglocError

__all__ = [
    "atomic_write",
    "check_replaceable",
    "disk_full_error",
    "ensure_dir",
    "is_disk_full",
    "pid_alive",
    "remove_stale_temps",
    "temp_path",
]

#: errno values that mean "the file system (or the user's quota) has no room left".
NO_SPACE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})
_NO_SPACE_TEXT = ("no space left on device", "disk quota exceeded")
#: ``.<name>.tmp-<pid><suffix>``: the temporary names :func:`temp_path` makes.
_TEMP_RE = re.compile(r"^\.(?P<name>.+)\.tmp-(?P<pid>\d+)(?P<suffix>\.[^.]*)?$")


# -- full disk -----------------------------------------------------------------------------


def is_disk_full(err: BaseException | None) -> bool:
    """Return whether ``err`` (or an exception it was raised from) means the disk is full.

    Recognises ``OSError`` with errno ``ENOSPC``/``EDQUOT`` and, for libraries that lose the
    errno (h5py, torch's C++ writer), the words "No space left on device" in a message.
    """
    seen: set[int] = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        if isinstance(err, DiskFullError):
            return True
        if isinstance(err, OSError) and err.errno is not None:
            if err.errno in NO_SPACE_ERRNOS:
                return True
        elif any(t in str(err).lower() for t in _NO_SPACE_TEXT):
            return True
        err = err.__cause__ or err.__context__
    return False


def disk_full_error(path, err: BaseException | None = None) -> DiskFullError:
    """Return the :class:`DiskFullError` for a failed write of ``path``."""
    quota = False
    while err is not None and not quota:
        quota = isinstance(err, OSError) and err.errno == errno.EDQUOT
        err = err.__cause__ or err.__context__
    why = "disk quota exceeded" if quota else "the file system is full"
    return DiskFullError(
        f"no space left on device: {path} ({why}; the file was not written and nothing was "
        "replaced: free some space and run again)"
    )


def _no_room_left(folder: Path) -> bool:
    """Whether ``folder``'s file system has (almost) no block left for this user."""
    try:
        st = os.statvfs(folder)
    except OSError:
        return False
    free = st.f_bfree if os.geteuid() == 0 else st.f_bavail  # root may use reserved blocks
    return free * st.f_frsize < 64 * 1024


# -- atomic writes -------------------------------------------------------------------------


def temp_path(path) -> Path:
    """Return the temporary sibling ``.<name>.tmp-<pid><suffix>`` that :func:`atomic_write` uses."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}{path.suffix}")


def _fsync(path: Path, directory: bool = False) -> None:
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if directory else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(
    path,
    write: Callable[[Path], object],
    *,
    is_ours: Callable[[Path], bool] | None = None,
    what: str = "a file hgloc writes",
) -> Path:
    """Call ``write(tmp)`` on a temporary sibling of ``path``, then rename it to ``path``.

    The temporary name is ``.<name>.tmp-<pid><suffix>`` (the suffix kept for writers that
    infer a format from it); it is flushed to disk before the rename and removed if anything
    fails, so ``path`` is either the complete new file or untouched. Returns ``path``.

    Args:
        path: the file to write.
        write: writes the whole content to the path it is given.
        is_ours: when given and ``path`` exists, ``is_ours(path)`` must be true (the file is
            one hgloc made and may replace), else nothing is written.
        what: what ``is_ours`` accepts, for the message (``"an hgloc manifest"``).

    Raises:
        DiskFullError: ENOSPC/EDQUOT while writing, flushing or renaming ("no space left on
            device: PATH ...").
        HglocError: ``path`` is a folder, or exists and ``is_ours`` rejects it.
    """
    path = Path(path)
    if path.is_dir():
        raise HglocError(f"{path}: is a folder; refusing to replace it with {what}")
    if is_ours is not None:
        check_replaceable(path, is_ours, what)
    tmp = temp_path(path)
    try:
        write(tmp)
        _fsync(tmp)
        os.replace(tmp, path)
    except Exception as err:
        if isinstance(err, HglocError) and not isinstance(err, DiskFullError):
            raise
        if is_disk_full(err) or (
            isinstance(err, (OSError, RuntimeError)) and _no_room_left(path.parent)
        ):
            raise disk_full_error(path, err) from err
        raise
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
    with contextlib.suppress(OSError):  # the rename itself durable; not every FS allows it
        _fsync(path.parent, directory=True)
    return path


def check_replaceable(path, is_ours: Callable[[Path], bool], what: str) -> None:
    """Refuse a ``path`` that exists and that ``is_ours`` does not recognise.

    Raises:
        HglocError: "PATH: exists and is not <what>; refusing to replace it (move it away or
            choose another path)".
    """
    path = Path(path)
    if (path.exists() or path.is_symlink()) and not is_ours(path):
        raise HglocError(
            f"{path}: exists and is not {what}; refusing to replace it "
            "(move it away or choose another path)"
        )


def pid_alive(pid: int) -> bool:
    """Return whether process ``pid`` exists on this machine (a process of another user counts)."""
    if pid <= 0:
        return True  # not a real process id: never treat its files as abandoned
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except (OverflowError, ValueError):
        return False  # no such pid can exist
    return True


def remove_stale_temps(folder, pattern: str = "*") -> list[Path]:
    """Remove the temporary files of dead processes in ``folder``; return what was removed.

    Only files named ``.<name>.tmp-<pid><suffix>`` (what :func:`atomic_write` makes) whose
    ``<name>`` matches the glob ``pattern`` and whose process ``<pid>`` is no longer alive
    are removed: a killed run's leftovers go, a running writer's file stays. Process ids are
    local to a machine, so folders shared between machines should be written by one at a
    time (``prepare`` locks them, see :func:`folder_lock`).
    """
    folder = Path(folder)
    removed = []
    try:
        entries = list(folder.iterdir())
    except (FileNotFoundError, NotADirectoryError):
        return removed
    for p in entries:
        m = _TEMP_RE.match(p.name)
        if m is None or not fnmatch.fnmatchcase(m["name"], pattern):
            continue
        if p.is_symlink() or not p.is_file() or pid_alive(int(m["pid"])):
            continue
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
            removed.append(p)
    return removed


# -- output folders ------------------------------------------------------------------------


def _first_existing(path: Path) -> Path:
    p = path
    while not (p.exists() or p.is_symlink()) and p != p.parent:
        p = p.parent
    return p


def ensure_dir(path, what: str = "output folder", *, create: bool = True) -> Path:
    """Create folder ``path`` (and its parents) or check that it could be; return it.

    With ``create=False`` nothing is made: only what would stop the creation is checked
    (an existing file in the way, a parent that is a regular file, no write permission).

    Raises:
        HglocError: naming ``path`` and the problem: it, or one of its parents, is a regular
            file; permission denied; a read-only file system.
        DiskFullError: no space left to create it.
    """
    path = Path(path)
    base = _first_existing(path)
    if base.exists() and not base.is_dir():
        if base == path:
            raise HglocError(f"{what} {path}: exists and is a file, not a folder")
        raise HglocError(
            f"{what} {path}: cannot be created, {base} is a regular file, not a folder"
        )
    if base != path and not os.access(base, os.W_OK | os.X_OK):
        raise HglocError(f"{what} {path}: cannot be created, permission denied in {base}")
    if base == path and not os.access(path, os.W_OK | os.X_OK):
        raise HglocError(f"{what} {path}: not writable (permission denied)")
    if not create:
        return path
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise HglocError(f"{what} {path}: exists and is not a folder") from None
    except NotADirectoryError:
        base = _first_existing(path)
        raise HglocError(
            f"{what} {path}: cannot be created, {base} is a regular file, not a folder"
        ) from None
    except PermissionError as err:
        raise HglocError(
            f"{what} {path}: cannot be created, permission denied ({err.filename})"
        ) from None
    except OSError as err:
        if is_disk_full(err):
            raise disk_full_error(path, err) from None
        if err.errno == errno.EROFS:
            raise HglocError(f"{what} {path}: cannot be created, read-only file system") from None
        raise HglocError(f"{what} {path}: cannot be created ({err.strerror})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise HglocError(f"{what} {path}: not writable (permission denied)")
    return path
