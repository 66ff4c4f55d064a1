"""Strict parsing of the numbers in text pose files (Cambridge ``dataset_*.txt``, pose lists).

Kept apart from the readers so that each of them (hgloc.data.readers.cambridge, hgloc.data.readers.posefile)
says the same thing about a bad field, and so that the dataset readers stay free of torch.
"""

from __future__ import annotations

import math

from hgloc.errors import DataError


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
