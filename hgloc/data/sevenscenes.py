"""Microsoft 7-Scenes: file formats, scene facts and (below) the dataset reader.

Layout of one scene as downloaded and extracted::

    ROOT/<scene>/TrainSplit.txt          lines "sequence1", "sequence2", ...
    ROOT/<scene>/TestSplit.txt
    ROOT/<scene>/seq-01/frame-000000.color.png   640x480 RGB
    ROOT/<scene>/seq-01/frame-000000.depth.png   640x480 uint16 millimetres, 0/65535 invalid
    ROOT/<scene>/seq-01/frame-000000.pose.txt    4x4 world_from_cam, "%.7e"-style values

or, as the official archives: ``ROOT/<scene>.zip`` holding ``<scene>/TrainSplit.txt``,
``<scene>/TestSplit.txt`` and one ``<scene>/seq-XX.zip`` per sequence.
"""

from __future__ import annotations

import re

import numpy as np

#: The seven scenes, with the paper's Table 1 frame counts and spatial extents.
SCENES: dict[str, dict] = {
    "chess": {"train": 4000, "test": 2000, "extent": "3x2x1m"},
    "fire": {"train": 2000, "test": 2000, "extent": "2.5x1x1m"},
    "heads": {"train": 1000, "test": 1000, "extent": "2x0.5x1m"},
    "office": {"train": 6000, "test": 4000, "extent": "2.5x2x1.5m"},
    "pumpkin": {"train": 4000, "test": 2000, "extent": "2.5x2x1m"},
    "redkitchen": {"train": 7000, "test": 5000, "extent": "4x3x1.5m"},
    "stairs": {"train": 2000, "test": 1000, "extent": "2.5x2x1.5m"},
}

#: Kinect colour camera intrinsics commonly used with 7-Scenes (pixels, 640x480).
KINECT_INTRINSICS = {"fx": 585.0, "fy": 585.0, "cx": 320.0, "cy": 240.0}

SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}

_SEQUENCE_RE = re.compile(r"^\s*sequence\s*(\d+)\s*$", re.IGNORECASE)


def format_pose_value(v: float) -> str:
    """Return one pose value as the real files write it: ``%.7e``, 3-digit exponent, width 15."""
    mantissa, exponent = f"{v:.7e}".split("e")
    return f"{mantissa}e{exponent[0]}{int(exponent[1:]):03d}".rjust(15)


def format_pose(world_from_cam: np.ndarray) -> str:
    """Return the text of a ``frame-XXXXXX.pose.txt`` file for a 4x4 matrix.

    Each value is followed by a TAB and each row ends in CRLF, as in the real dataset.
    """
    T = np.asarray(world_from_cam, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"pose matrix must be 4x4, got shape {T.shape}")
    return "".join("".join(format_pose_value(v) + "\t" for v in row) + "\r\n" for row in T)


def parse_pose(text: str, name: str = "pose") -> np.ndarray:
    """Return the 4x4 float64 matrix of a pose file's text.

    Raises:
        ValueError: naming ``name``, when the text does not hold exactly 16 finite numbers.
    """
    try:
        values = [float(tok) for tok in text.split()]
    except ValueError as err:
        raise ValueError(f"{name}: malformed pose file ({err})") from None
    if len(values) != 16:
        raise ValueError(f"{name}: malformed pose file: expected 16 values, found {len(values)}")
    T = np.array(values, dtype=np.float64).reshape(4, 4)
    if not np.isfinite(T).all():
        raise ValueError(f"{name}: malformed pose file: non-finite values")
    return T


def format_split(sequences: list[int]) -> str:
    """Return the text of a ``TrainSplit.txt``/``TestSplit.txt`` listing ``sequences``."""
    return "".join(f"sequence{s}\r\n" for s in sequences)


def parse_split(text: str, name: str = "split file") -> list[int]:
    """Return the sequence numbers listed in a split file's text (``sequence1`` ...)."""
    seqs = []
    for lineno, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        m = _SEQUENCE_RE.match(line)
        if m is None:
            raise ValueError(f"{name}: line {lineno}: expected 'sequenceN', got {line.strip()!r}")
        seqs.append(int(m.group(1)))
    if not seqs:
        raise ValueError(f"{name}: lists no sequence")
    return seqs


def sequence_dirname(seq: int) -> str:
    """Return the folder name of sequence ``seq`` (``seq-01``)."""
    return f"seq-{seq:02d}"


def frame_stem(frame: int) -> str:
    """Return the file stem of frame ``frame`` (``frame-000000``)."""
    return f"frame-{frame:06d}"
