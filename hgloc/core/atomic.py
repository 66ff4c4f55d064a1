"""Files that are never half-written: atomic writes, output folders, stale temps, full disks.

Folder locks are in :mod:`hgloc.core.locks`; the record of what hgloc wrote in an output
folder (``.hgloc-outputs.json``) is in :mod:`hgloc.core.ownership`.

Every file hgloc writes goes through :func:`atomic_write`: the content is written to a
temporary sibling ``.<name>.tmp-<pid><suffix>`` and renamed over the target, so the target is
either the complete new file or untouched. A full disk (``ENOSPC``, or ``EDQUOT`` for a
quota) anywhere in the write or the rename ends in :class:`~hgloc.core.errors.DiskFullError`
("no space left on device: PATH ...") with the temporary file removed. Temporary files left
by a process that was killed are removed by the next writer of the folder
(:func:`remove_stale_temps`), never those of a process that is still running. An output
folder written by one process at a time is held with :func:`hgloc.core.locks.folder_lock`.

Outputs (docs/security.md, "Outputs: nothing that is not ours is replaced"): a path is
written only if it does not exist or is a regular file this command wrote before. Every
:func:`atomic_write` refuses a folder, a device, a FIFO, a socket and a symlink whose target
lies outside the file's folder (:func:`check_target`); :func:`check_output` adds the rest of
the rule for a command's own outputs: never one of its inputs, never a file its recogniser
(``is_ours``) does not accept. The commands whose outputs share a folder with a user's files
use the ownership record instead of a recogniser
(:func:`hgloc.core.ownership.write_recorded`).
"""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import os
import re
import stat
from collections.abc import Callable, Iterable
from pathlib import Path

from hgloc.core.errors import DiskFullError, HglocError, WriteError

__all__ = [
    "atomic_write",
    "check_output",
    "check_replaceable",
    "check_target",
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

    Args:
        err: the exception to test; its ``__cause__``/``__context__`` chain is followed.
            None gives False.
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
    """Return the :class:`~hgloc.core.errors.DiskFullError` for a failed write of ``path``.

    Args:
        path: the file that could not be written, as the message names it.
        err: the error the write met, if any; an ``EDQUOT`` in its chain makes the message
            say "disk quota exceeded" rather than "the file system is full".
    """
    quota = False
    while err is not None and not quota:
        quota = isinstance(err, OSError) and err.errno == errno.EDQUOT
        err = err.__cause__ or err.__context__
    why = "disk quota exceeded" if quota else "the file system is full"
    return DiskFullError(
        f"no space left on device: {path} ({why}; the file was not written and nothing was "
        "replaced: free some space and run again)"
    )


def write_error(path, tmp, err: OSError) -> WriteError:
    """Return the :class:`~hgloc.core.errors.WriteError` for ``path``, whose write met ``err``.

    Args:
        path: the file that could not be written, as the message names it.
        tmp: its temporary sibling (an error about it is about ``path``).
        err: the error the write met; the file it names, when another one (an input the
            write read), is named too.
    """
    reason = err.strerror or str(err)
    if err.filename is not None and str(err.filename) not in (str(tmp), str(path)):
        reason = f"{err.filename}: {reason}"
    error = WriteError(f"cannot write {path}: {reason} (nothing was written or replaced)")
    error.errno = err.errno  # what went wrong, for callers (``str`` stays the message)
    return error


def _no_room_left(folder: Path) -> bool:
    """Whether ``folder``'s file system has (almost) no block left for this user.

    A file system without blocks at all (``/proc``, ``/sys``: no storage to be full) never
    is: a write failing there failed for another reason, which its own error says.
    """
    try:
        st = os.statvfs(folder)
    except OSError:
        return False
    if st.f_blocks == 0:
        return False
    free = st.f_bfree if os.geteuid() == 0 else st.f_bavail  # root may use reserved blocks
    return free * st.f_frsize < 64 * 1024


# -- atomic writes -------------------------------------------------------------------------


def temp_path(path) -> Path:
    """Return the temporary sibling ``.<name>.tmp-<pid><suffix>`` that :func:`atomic_write` uses.

    Args:
        path: the file to be written; ``<pid>`` is this process's id.
    """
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
    sweep: bool = True,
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
        sweep: remove the temporary files a killed writer of ``path`` left (it lists the
            folder); False for a writer of many files that ran :func:`remove_stale_temps`
            on the folder once before (``hgloc views``: linear, not quadratic, in the files).

    Raises:
        DiskFullError: ENOSPC/EDQUOT while writing, flushing or renaming ("no space left on
            device: PATH ...").
        WriteError: any other ``OSError`` of the write ("cannot write PATH: REASON"; an
            ``OSError`` too).
        HglocError: ``path`` is not a file that may be written (:func:`check_target`: a
            folder, a device, a FIFO, a symlink out of its folder), or exists and
            ``is_ours`` rejects it.
    """
    path = Path(path)
    check_target(path, what)
    if is_ours is not None:
        check_replaceable(path, is_ours, what)
    if sweep:
        remove_stale_temps(path.parent, _glob_escape(path.name))  # what a killed writer left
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
        if isinstance(err, OSError):
            raise write_error(path, tmp, err) from err
        raise
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
    with contextlib.suppress(OSError):  # the rename itself durable; not every FS allows it
        _fsync(path.parent, directory=True)
    return path


def check_replaceable(path, is_ours: Callable[[Path], bool], what: str) -> None:
    """Refuse a ``path`` that exists and that ``is_ours`` does not recognise.

    Args:
        path: the file about to be written; a missing one passes.
        is_ours: whether an existing file is one hgloc made and may replace.
        what: what ``is_ours`` accepts, for the message (``"an hgloc manifest"``).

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


def _glob_escape(name: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


def _kind(mode: int) -> str:
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def check_target(path, what: str = "a file hgloc writes") -> None:
    """Refuse a ``path`` that no hgloc writer may replace, whatever it holds.

    Refused: a folder; a device, FIFO or socket (``--output /dev/null`` would replace the
    device node with a regular file); a symlink whose target lies outside the folder of
    ``path`` (the write would land elsewhere, or replace the link to another file). A
    missing path, a regular file and a symlink to a regular file in the same folder pass.

    Args:
        path: the file about to be written.
        what: what would be written there, for the message.

    Raises:
        HglocError: naming ``path`` and what it is.
    """
    path = Path(path)
    try:
        st = os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        return
    if stat.S_ISLNK(st.st_mode):
        target = path.resolve()
        if not target.is_relative_to(path.parent.resolve()):
            raise HglocError(
                f"{path}: is a symlink to {target}, outside its folder; refusing to replace "
                f"it with {what} (remove the link or choose another path)"
            )
        try:
            st = os.stat(path)
        except FileNotFoundError:
            return
    if stat.S_ISDIR(st.st_mode):
        raise HglocError(f"{path}: is a folder; refusing to replace it with {what}")
    if not stat.S_ISREG(st.st_mode):
        raise HglocError(
            f"{path}: is {_kind(st.st_mode)}, not a regular file; refusing to replace it "
            f"with {what} (choose a file path)"
        )


def check_output(
    path,
    is_ours: Callable[[Path], bool],
    what: str,
    *,
    inputs: Iterable[tuple[str, object]] = (),
) -> None:
    """Check, before any work, that a command may write its output ``path``: the one rule.

    ``path`` may be written only if it does not exist or is a regular file this command
    wrote before (``is_ours`` recognises it, by content or a sidecar); never a folder,
    device, FIFO or outside symlink (:func:`check_target`), never one of the command's
    ``inputs`` (``(role, path)`` pairs such as ``("the checkpoint (--checkpoint)", ckpt)``).

    Args:
        path: the output file the command is about to write.
        is_ours: whether an existing file at ``path`` is one this command wrote before.
        what: what ``is_ours`` accepts, for the message (``"an hgloc manifest"``).
        inputs: the command's inputs as ``(role, path)`` pairs; ``path`` may be none of them
            (compared with ``os.path.samefile``, so links and relative paths count).

    Raises:
        HglocError: naming ``path`` and why it is refused.
    """
    path = Path(path)
    check_target(path, what)
    if path.exists():
        for role, source in inputs:
            with contextlib.suppress(OSError):
                if os.path.samefile(path, source):
                    raise HglocError(
                        f"{path}: is {role}; refusing to replace an input with {what} "
                        "(choose another path)"
                    )
    check_replaceable(path, is_ours, what)


def pid_alive(pid: int) -> bool:
    """Return whether process ``pid`` exists on this machine (a process of another user counts).

    Args:
        pid: the process id; zero or negative counts as alive (never a dead writer's).
    """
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
    time (``prepare`` locks them, see :func:`hgloc.core.locks.folder_lock`).

    Args:
        folder: the folder to sweep (not recursively); a missing one removes nothing.
        pattern: a glob that the temporary file's ``<name>`` (the target's name) must
            match; ``"*"`` sweeps every target's leftovers.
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

    Args:
        path: the folder to create (or check).
        what: what the folder is, as the messages begin (``"output folder"``).
        create: make the folder (and its parents); False checks only that it could be made.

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
