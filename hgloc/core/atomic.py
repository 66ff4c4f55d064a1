"""Files that are never half-written: atomic writes, output folders, stale temps, full disks.

Folder locks are in :mod:`hgloc.core.locks`.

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
(``is_ours``) does not accept.

Ownership (the record of what hgloc wrote): a file's shape is no proof that hgloc wrote it
(a published ``chess_hloc.txt`` copied in as ``estimates.txt`` reads as a pose list), so the
commands whose outputs share a folder with a user's files (``eval``, ``export``, ``views``,
plots and tables) keep a record in each output folder, :data:`RECORD_NAME`
(``.hgloc-outputs.json``: ``{"version": 1, "files": {name: {"sha256": hex, "size": bytes}}}``),
updated atomically under a lock on the folder each time hgloc writes an output there
(:func:`record_outputs`; ``atomic_write(..., record=True)`` does both). A file is hgloc's
(:func:`is_recorded`) only when the record lists its name *and* its content still has the
recorded size and SHA-256: a file the user edited since is theirs. :func:`check_owned`
checks a command's targets before any work and names every foreign file at once;
:func:`remove_recorded` deletes hgloc's own stale outputs (and never anything else). A folder
written by an hgloc from before the record (issue 29) has none: its files are
foreign, and the refusal says to remove them or pick another ``--out``. A process killed
between a rename and the record update leaves one file unrecorded: the next run names it
(the safe direction: nothing of the user's is ever claimed).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import fnmatch
import hashlib
import json
import os
import re
import stat
from collections.abc import Callable, Iterable
from pathlib import Path

from hgloc.core.errors import DiskFullError, HglocError, WriteError

__all__ = [
    "RECORD_NAME",
    "atomic_write",
    "check_output",
    "check_owned",
    "check_replaceable",
    "check_target",
    "disk_full_error",
    "ensure_dir",
    "file_digest",
    "is_disk_full",
    "is_recorded",
    "pid_alive",
    "read_record",
    "record_outputs",
    "remove_recorded",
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
    record: bool = False,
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
        record: the ownership rule instead of a recogniser: an existing ``path`` must be
            listed unchanged in its folder's record (:func:`is_recorded`), and the new file
            is recorded there once written (:func:`record_outputs`).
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
            ``is_ours`` rejects it, or (``record``) hgloc has no record of writing it.
    """
    path = Path(path)
    check_target(path, what)
    if is_ours is not None:
        check_replaceable(path, is_ours, what)
    if record:
        check_owned([path], what=what)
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
    if record:
        record_outputs([path])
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


# -- ownership: the record of what hgloc wrote ---------------------------------------------

#: The file in each output folder that lists what hgloc wrote there (module docstring).
RECORD_NAME = ".hgloc-outputs.json"
_RECORD_VERSION = 1
_RECORD_MAX_BYTES = 64 << 20
_HEX = frozenset("0123456789abcdef")


def file_digest(path) -> dict:
    """Return ``{"sha256": hex digest, "size": bytes}`` of the regular file ``path``.

    Args:
        path: the file to hash, read in 1 MiB chunks.
    """
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as fh:
        while chunk := fh.read(1 << 20):
            h.update(chunk)
            size += len(chunk)
    return {"sha256": h.hexdigest(), "size": size}


def _valid_entry(name, entry) -> bool:
    return (
        isinstance(name, str)
        and name not in ("", ".", "..")
        and "/" not in name
        and isinstance(entry, dict)
        and isinstance(entry.get("sha256"), str)
        and len(entry["sha256"]) == 64
        and set(entry["sha256"]) <= _HEX
        and type(entry.get("size")) is int
        and entry["size"] >= 0
    )


def read_record(folder) -> dict[str, dict]:
    """Return ``{name: {"sha256", "size"}}``: what hgloc recorded writing in ``folder``.

    A folder without a record (nothing written there yet, or written by an older hgloc)
    gives ``{}``.

    Args:
        folder: the output folder whose :data:`RECORD_NAME` is read.

    Raises:
        HglocError: the record exists but is not one (not a regular file, over 64 MiB, not
            JSON, another version, a malformed entry), naming it and what to do.
    """
    path = Path(folder) / RECORD_NAME
    try:
        st = os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):
        return {}
    why = None
    if not stat.S_ISREG(st.st_mode) or st.st_size > _RECORD_MAX_BYTES:
        why = "not a regular file" if not stat.S_ISREG(st.st_mode) else "over 64 MiB"
    else:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError, RecursionError) as err:
            data, why = None, f"unreadable: {type(err).__name__}"
        files = data.get("files") if isinstance(data, dict) else None
        if why is None and (
            not isinstance(files, dict)
            or data.get("version") != _RECORD_VERSION
            or not all(_valid_entry(n, e) for n, e in files.items())
        ):
            why = f"not a version-{_RECORD_VERSION} record with valid entries"
    if why is not None:
        raise HglocError(
            f"{path}: is not a valid record of the files hgloc wrote in this folder ({why}); "
            "remove it (every file there then counts as not hgloc's) or pick another --out"
        )
    return files


def _matches(path: Path, entries: dict) -> bool:
    entry = entries.get(path.name)
    if entry is None or path.is_symlink() or not path.is_file():
        return False
    try:
        return path.stat().st_size == entry["size"] and file_digest(path) == {
            "sha256": entry["sha256"],
            "size": entry["size"],
        }
    except OSError:
        return False


def is_recorded(path) -> bool:
    """Whether hgloc wrote ``path``: its folder's record lists the name with this very content.

    False for a missing file, a symlink, a file not in the record, and a file whose size or
    SHA-256 differs from the record's (edited since: no longer hgloc's).

    Args:
        path: the file to test, against the record in its own folder.

    Raises:
        HglocError: the folder's record is damaged (:func:`read_record`).
    """
    path = Path(path)
    return _matches(path, read_record(path.parent))


def check_owned(
    paths, *, what: str = "a file hgloc wrote", hint: str = "pick another --out"
) -> None:
    """Check, before any work, that writing ``paths`` replaces only files hgloc wrote.

    Each path must pass :func:`check_target` and, when it exists, be :func:`is_recorded`.
    Every foreign file is named in one error, so that one run tells the user all of them.

    Args:
        paths: the files a command is about to write (in any folders).
        what: what the command writes there, for the message (``"an hgloc evaluation output"``).
        hint: the way out besides removing the files (``"pick another --out"``).

    Raises:
        HglocError: "PATH: exists and is not <what> ..." for one file, "N files exist that
            are not <what>: PATH, PATH ..." for several; or a record that is damaged.
    """
    paths = [Path(p) for p in paths]
    records: dict[Path, dict] = {}
    foreign = []
    for p in paths:
        check_target(p, what)
        if p.name == RECORD_NAME:
            raise HglocError(f"{p}: is hgloc's record of its outputs, not an output")
        if p.exists() or p.is_symlink():
            if p.parent not in records:
                records[p.parent] = read_record(p.parent)
            if not _matches(p, records[p.parent]):
                foreign.append(p)
    if not foreign:
        return
    one = len(foreign) == 1
    head = (
        f"{foreign[0]}: exists and is not {what}"
        if one
        else f"{len(foreign)} files exist that are not {what}: {', '.join(map(str, foreign))}"
    )
    it = "it" if one else "them"
    raise HglocError(
        f"{head}; refusing to replace {it}: hgloc replaces only files that the record of "
        f"its outputs ({RECORD_NAME} in the folder) lists unchanged, and a folder written by "
        f"an hgloc from before that record has none (remove {it} or {hint})"
    )


@contextlib.contextmanager
def _record_lock(folder: Path):
    """Hold ``flock(LOCK_EX)`` on ``folder`` itself while its record is read and rewritten."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        with contextlib.suppress(OSError):  # no locks on this file system: one writer assumed
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _update_record(folder: Path, change: Callable[[dict], object]) -> None:
    with _record_lock(folder):
        entries = dict(read_record(folder))
        change(entries)
        live = {n: e for n, e in sorted(entries.items()) if (folder / n).is_file()}
        text = json.dumps({"version": _RECORD_VERSION, "files": live}, indent=1) + "\n"
        atomic_write(
            folder / RECORD_NAME,
            lambda p: p.write_text(text, encoding="utf-8"),
            what="hgloc's record of its outputs",
        )


def record_outputs(paths) -> None:
    """Record ``paths`` (files hgloc has just written) in their folders' records.

    One atomic rewrite of each folder's record, under a lock on the folder, so concurrent
    writers of one folder lose no entry; entries of files that are gone are dropped.

    Args:
        paths: the files just written, in any folders; each is hashed as it is now.
    """
    by_folder: dict[Path, list[Path]] = {}
    for p in map(Path, paths):
        by_folder.setdefault(p.parent, []).append(p)
    for folder, files in by_folder.items():
        digests = {p.name: file_digest(p) for p in files}
        _update_record(folder, lambda entries, d=digests: entries.update(d))


def remove_recorded(paths) -> list[Path]:
    """Delete those of ``paths`` that hgloc wrote (:func:`is_recorded`); return them.

    A file not in the record, or changed since hgloc wrote it, is left where it is. For a
    rerun that writes fewer outputs than the last one (``views --count``): its own old ones go.

    Args:
        paths: the candidate files, in any folders; missing ones are skipped.

    Returns:
        The paths that were deleted (and dropped from their folders' records).
    """
    removed = []
    records: dict[Path, dict] = {}
    for p in map(Path, paths):
        if p.parent not in records:
            records[p.parent] = read_record(p.parent)
        if _matches(p, records[p.parent]):
            p.unlink()
            removed.append(p)
    for folder in {p.parent for p in removed}:
        _update_record(folder, lambda entries: None)  # drops the removed files' entries
    return removed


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
