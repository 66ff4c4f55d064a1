"""Strict parsing of the numbers in text pose files (Cambridge ``dataset_*.txt``, pose lists).

Kept apart from the readers so that each of them (hgloc.data.readers.cambridge,
hgloc.data.readers.posefile) says the same thing about a bad field, and so that the dataset
readers stay free of torch.
"""

from __future__ import annotations

import io
import math
import os
import re
import stat
from collections.abc import Iterator
from pathlib import Path

from hgloc.core.errors import DataError

__all__ = [
    "MAX_LINE_CHARS",
    "MAX_POSITION_M",
    "MAX_TEXT_BYTES",
    "check_position",
    "parse_numbers",
    "read_text_file",
    "text_lines",
]

#: Largest accepted translation (camera centre) in any axis, metres (model units for a COLMAP
#: model without ``--scale``), in every reader: the scenes hgloc localizes in span at most a
#: few hundred metres around their origin, so a value beyond 10 km is a broken row.
MAX_POSITION_M = 1e4


def check_position(t, where: str, what: str = "camera centre") -> None:
    """Raise :class:`DataError` naming ``where`` when ``t`` is not a plausible position.

    That is: a value that is not finite, or farther than :data:`MAX_POSITION_M` from the
    origin in an axis.

    Args:
        t: the position, 3 values (metres; model units for a COLMAP model without ``--scale``).
        where: the file and line, the message's prefix.
        what: what the values are, for the message (``camera centre``, ``translation``).
    """
    values = [float(v) for v in t]
    if not all(math.isfinite(v) for v in values):
        raise DataError(f"{where}: {what} {' '.join(map(repr, values))} is not finite")
    if max((abs(v) for v in values), default=0.0) > MAX_POSITION_M:
        raise DataError(
            f"{where}: {what} {' '.join(f'{v:g}' for v in values)} is more than "
            f"{MAX_POSITION_M:g} m from the origin: not a plausible position"
        )


def parse_numbers(fields: list[str], where: str, names) -> list[float]:
    """Return ``fields`` as finite floats.

    Args:
        fields: the text fields of one line.
        where: the file and line, the message's prefix.
        names: the column names, one per field (``"XYZWPQR"`` names each by a letter); a
            field past the last name is not read.

    Raises:
        DataError: a field that is not a finite number, naming its column (``names[i]``)
            and ``where`` (file and line).
    """
    out = []
    for col, text in zip(names, fields):
        try:
            v = float(text)
        except ValueError:
            raise DataError(f"{where}: {col} is not a number: {text!r}") from None
        if not math.isfinite(v):
            raise DataError(f"{where}: {col} is not finite: {text!r}")
        out.append(v)
    return out


def read_text_file(path: Path, what: str) -> str:
    """Return a UTF-8 text file's content (a BOM dropped, universal newlines).

    Args:
        path: the file.
        what: what the file is, for messages (``pose file``).

    Raises:
        DataError: ``PATH: ...`` naming ``what`` (e.g. "pose file"): missing, a folder, not
            UTF-8, or unreadable.
    """
    try:
        return Path(path).read_text(encoding="utf-8-sig")
    except IsADirectoryError:
        raise DataError(f"{path}: is a directory, not a {what}") from None
    except FileNotFoundError:
        raise DataError(f"{path}: {what} not found") from None
    except UnicodeDecodeError as err:
        raise DataError(f"{path}: not a UTF-8 text file ({err.reason})") from None
    except OSError as err:
        raise DataError(f"{path}: cannot read: {err.strerror or err}") from None


#: Largest text file a streamed reader accepts (:func:`text_lines`), bytes: a pose file of
#: every frame of a large scene is a few MB; /dev/zero or a runaway pipe stops here.
MAX_TEXT_BYTES = 256 << 20
#: Longest accepted line of a streamed text file, characters (a pose line is ~100).
MAX_LINE_CHARS = 64 << 10
_PIPE_LINK = re.compile(r"pipe:\[\d+\]")


def _is_open_pipe(path: Path) -> bool:
    """Whether ``path`` is a link to a pipe this process holds open.

    Such as ``/dev/fd/63`` of bash's ``<(...)`` or ``/dev/stdin`` of a pipeline: its writer
    exists, or it already ended.
    """
    p = str(path)
    for _ in range(40):
        try:
            target = os.readlink(p)
        except OSError:
            return False
        if _PIPE_LINK.fullmatch(target):
            return True
        p = os.path.join(os.path.dirname(p), target)
    return False


def _refusal(path: Path, mode: int, what: str) -> str | None:
    if stat.S_ISDIR(mode):
        return f"{path}: is a directory, not a {what}"
    if stat.S_ISFIFO(mode) and not _is_open_pipe(path):
        return (
            f"{path}: is a named FIFO, not a {what}: reading it would wait for a writer that "
            "may never come (give a regular file, or a pipe such as <(cat FIFO))"
        )
    if not (stat.S_ISREG(mode) or stat.S_ISFIFO(mode)):
        kind = "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "a socket"
        return f"{path}: is {kind}, not a {what} (give a regular file or a pipe)"
    return None


class _Bounded(io.RawIOBase):
    """A file descriptor's bytes, refused past ``limit`` with a :class:`DataError`."""

    def __init__(self, fd: int, path: Path, what: str, limit: int):
        super().__init__()
        self._file = io.FileIO(fd, "r", closefd=True)
        self._path, self._what, self._limit, self._total = path, what, limit, 0

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        n = self._file.readinto(buffer) or 0
        self._total += n
        if self._total > self._limit:
            raise DataError(
                f"{self._path}: more than {self._limit} bytes: too large for a {self._what}"
            )
        return n

    def close(self) -> None:
        self._file.close()
        super().close()


def _open_fd(path: Path, what: str) -> int:
    try:
        why = _refusal(path, os.stat(path).st_mode, what)  # before opening: no device is opened
        if why is None:
            fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except (FileNotFoundError, NotADirectoryError):
        raise DataError(f"{path}: {what} not found") from None
    except OSError as err:
        raise DataError(f"{path}: cannot read: {err.strerror or err}") from None
    if why is None:
        why = _refusal(path, os.fstat(fd).st_mode, what)  # what was opened, not a swapped path
        if why is None:
            os.set_blocking(fd, True)
            return fd
        os.close(fd)
    raise DataError(why)


def text_lines(
    path, what: str, *, max_bytes: int = MAX_TEXT_BYTES, max_line: int = MAX_LINE_CHARS
) -> Iterator[tuple[int, str]]:
    """Yield ``(line number from 1, line without its end)`` of a UTF-8 text file, read once.

    The file is streamed (a pipe or ``<(...)`` is read as it comes, exactly once); a UTF-8 BOM
    is dropped and CRLF/CR line ends read as LF. Regular files and pipes this process holds
    open (``/dev/fd/N``, ``/dev/stdin``) are read; a named FIFO is refused without being
    opened (reading it would wait for a writer forever if none comes), and so are devices
    (``/dev/zero``), sockets and folders.

    Args:
        path: the file (a regular file, or a pipe this process holds open).
        what: what the file is, for messages (``pose file``).
        max_bytes: the most bytes read before the file is refused (:data:`MAX_TEXT_BYTES`).
        max_line: the longest line accepted, characters (:data:`MAX_LINE_CHARS`).

    Raises:
        DataError: ``PATH: ...`` naming ``what``: missing, not a regular file or open pipe,
            more than ``max_bytes`` bytes, a line longer than ``max_line`` characters, not
            UTF-8, or unreadable.
    """
    path = Path(path)
    raw = _Bounded(_open_fd(path, what), path, what, max_bytes)
    n = 0
    try:
        with io.TextIOWrapper(io.BufferedReader(raw), encoding="utf-8-sig", newline=None) as f:
            while line := f.readline(max_line + 1):
                n += 1
                if len(line) > max_line:
                    raise DataError(
                        f"{path}:{n}: line longer than {max_line} characters: not a {what}"
                    )
                yield n, line.rstrip("\n")
    except UnicodeDecodeError as err:
        raise DataError(f"{path}:{n + 1}: not a UTF-8 text file ({err.reason})") from None
    except OSError as err:
        raise DataError(f"{path}: cannot read: {err.strerror or err}") from None
    finally:
        raw.close()
