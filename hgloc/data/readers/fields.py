"""Strict parsing of the numbers in text pose files (Cambridge ``dataset_*.txt``, pose lists).

Kept apart from the readers so that each of them (hgloc.data.readers.cambridge, hgloc.data.readers.posefile)
says the same thing about a bad field, and so that the dataset readers stay free of torch.
"""

from __future__ import annotations

import math
from pathlib import Path

from hgloc.errors import DataError

__all__ = ["MAX_POSITION_M", "check_position", "parse_numbers", "read_text_file"]

#: Largest accepted translation (camera centre) in any axis, metres (model units for a COLMAP
#: model without ``--scale``), in every reader: the scenes hgloc localizes in span at most a
#: few hundred metres around their origin, so a value beyond 10 km is a broken row.
MAX_POSITION_M = 1e4


def check_position(t, where: str, what: str = "camera centre") -> None:
    """Raise :class:`DataError` naming ``where`` when ``t`` is non-finite or farther than
    :data:`MAX_POSITION_M` from the origin in an axis."""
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
