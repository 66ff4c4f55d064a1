"""Ownership: the record of what hgloc wrote in each output folder.

A file's shape is no proof that hgloc wrote it (a published ``chess_hloc.txt`` copied in as
``estimates.txt`` reads as a pose list), so the commands whose outputs share a folder with a
user's files (``eval``, ``export``, ``views``, plots and tables) keep a record in each output
folder, :data:`RECORD_NAME` (``.hgloc-outputs.json``:
``{"version": 1, "files": {name: {"sha256": hex, "size": bytes}}}``), updated atomically under
a lock on the folder each time hgloc writes an output there (:func:`record_outputs`;
:func:`write_recorded` checks, writes and records one file). A file is hgloc's
(:func:`is_recorded`) only when the record lists its name *and* its content still has the
recorded size and SHA-256: a file the user edited since is theirs. :func:`check_owned`
checks a command's targets before any work and names every foreign file at once;
:func:`remove_recorded` deletes hgloc's own stale outputs (and never anything else). A folder
written by an hgloc from before the record (issue 29) has none: its files are foreign, and
the refusal says to remove them or pick another ``--out``. A process killed between a rename
and the record update leaves one file unrecorded: the next run names it (the safe
direction: nothing of the user's is ever claimed).

The files themselves, and the record, are written with :func:`hgloc.core.atomic.atomic_write`
(this module imports :mod:`hgloc.core.atomic`, never the reverse).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import stat
from collections.abc import Callable
from pathlib import Path

from hgloc.core.atomic import atomic_write, check_target
from hgloc.core.errors import HglocError

__all__ = [
    "RECORD_NAME",
    "check_owned",
    "file_digest",
    "is_recorded",
    "read_record",
    "record_outputs",
    "remove_recorded",
    "write_recorded",
]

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


def write_recorded(
    path,
    write: Callable[[Path], object],
    *,
    what: str = "a file hgloc writes",
    sweep: bool = True,
) -> Path:
    """Write ``path`` atomically by the ownership rule, and record it; return ``path``.

    An existing ``path`` must be listed unchanged in its folder's record
    (:func:`check_owned`); the file is then written with
    :func:`hgloc.core.atomic.atomic_write` and recorded there once written
    (:func:`record_outputs`).

    Args:
        path: the file to write.
        write: writes the whole content to the path it is given.
        what: what is written there, for the messages (``"an hgloc evaluation output"``).
        sweep: remove the temporary files a killed writer of ``path`` left (it lists the
            folder); False for a writer of many files that ran
            :func:`hgloc.core.atomic.remove_stale_temps` on the folder once before.

    Raises:
        DiskFullError: ENOSPC/EDQUOT while writing, flushing or renaming
            (:func:`hgloc.core.atomic.atomic_write`).
        WriteError: any other ``OSError`` of the write ("cannot write PATH: REASON").
        HglocError: ``path`` is not a file that may be written
            (:func:`hgloc.core.atomic.check_target`), or exists and hgloc has no record of
            writing it, or its folder's record is damaged.
    """
    path = Path(path)
    check_owned([path], what=what)
    atomic_write(path, write, what=what, sweep=sweep)
    record_outputs([path])
    return path
