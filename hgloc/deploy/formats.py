"""The pose files ``hgloc localize`` writes: its ``--format`` names and their recognisers.

The ``--format`` names, the benchmark's frame names of ``visloc``, and the recognisers that
let a rerun replace its own output and nothing else.
"""

from __future__ import annotations

import json
from pathlib import Path

from hgloc.data.readers.posefile import CSV_HEADER, NAMED_FORMATS
from hgloc.evaluation.outputs import is_our_pose_list
from hgloc.evaluation.score_inputs import normalise_name

__all__ = ["FORMATS", "is_our_output", "visloc_name"]

#: ``hgloc localize --format`` names -> ``(format, convention)``: the pose-file formats of
#: :data:`hgloc.data.readers.posefile.NAMED_FORMATS` and ``visloc``, the visual-localization
#: benchmark's world-to-camera lines named ``seq-XX/frame-XXXXXX.color.png``.
FORMATS = {**NAMED_FORMATS, "visloc": ("txt", "world_to_cam")}


def visloc_name(image) -> str:
    """Return an image's name in the ``visloc`` format.

    That is the benchmark's frame name (``seq-XX/frame-XXXXXX.color.png``,
    :func:`hgloc.evaluation.score_inputs.normalise_name`) when the path ends in a frame of a
    known layout, else the path as given (with ``/`` separators).

    Args:
        image: the image file's path, as given to ``hgloc localize``.
    """
    return normalise_name(Path(image).as_posix())


def _is_our_jsonl(path) -> bool:
    try:
        if Path(path).stat().st_size > 256 << 20:
            return False
        lines = Path(path).read_text(encoding="utf-8").splitlines()
        return all(
            isinstance(r := json.loads(line), dict) and "image" in r and "q" in r and "t" in r
            for line in lines
            if line.strip()
        )
    except (OSError, ValueError):
        return False


def _is_our_csv(path) -> bool:
    try:
        with open(path, "rb") as fh:
            head = fh.readline(256)
    except OSError:
        return False
    return head == b"" or head.rstrip(b"\r\n") == ",".join(CSV_HEADER).encode()


def is_our_output(path, format: str) -> bool:
    """Whether ``path`` is a file ``hgloc localize --format FORMAT`` may replace.

    That is an empty file or one in that format (a previous localize output), never anything
    else.

    Args:
        path: the existing ``--output`` file.
        format: the ``--format`` name, a key of :data:`FORMATS`.
    """
    fmt, _ = FORMATS[format]
    if fmt == "jsonl":
        return _is_our_jsonl(path)
    return _is_our_csv(path) if fmt == "csv" else is_our_pose_list(path)
