"""Other ground truths of 7-Scenes: the SfM and D-SLAM pseudo ground truth (pGT) files.

Brachmann et al., "On the Limits of Pseudo Ground Truth in Visual Camera Re-localisation"
(ICCV 2021), publish two more pose sets of every 7-Scenes frame in the repository
``tsattler/visloc_pseudo_gt_limitations``: ``pgt/sfm/7scenes/<scene>_{train,test}.txt``
(SfM pseudo ground truth) and ``pgt/dslam/7scenes/<scene>_{train,test}.txt`` (the
dataset's own KinectFusion poses, moved to the RGB camera). Each line is::

    seq-03/frame-000844.color.png qw qx qy qz tx ty tz f

the pose **world-to-camera** (``p_cam = R(q) p_world + t``, as COLMAP's) and ``f`` the RGB
focal length in pixels; one line per frame of the split, in no particular order. Reading
inverts the pose to hgloc's camera-to-world (``q`` rotates camera axes into the world,
``w >= 0``; ``t`` the camera centre). ``docs/data-format.md`` ("Other ground truths") has
the conventions and a worked example.

Lines are read strictly: blank lines, ``#`` comments, CRLF and a UTF-8 BOM are accepted;
anything else wrong (not 9 columns, a name that is not ``seq-XX/frame-XXXXXX.color.png``,
a value that is not a finite number, a quaternion off unit norm by more than
:data:`~hgloc.data.readers.posefile.UNIT_TOLERANCE`, a non-positive focal, a frame listed
twice) is a :class:`~hgloc.core.errors.DataError` naming ``FILE:LINE``.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import torch

from hgloc.core.errors import DataError
from hgloc.data.readers.fields import parse_numbers, read_text_file
from hgloc.data.readers.posefile import UNIT_TOLERANCE
from hgloc.geometry import canonical_quaternion, invert_pose

__all__ = [
    "PGT_COLUMNS",
    "PGT_SOURCES",
    "POSE_SOURCES",
    "PgtPose",
    "find_pgt_file",
    "format_pgt_line",
    "pgt_frame_name",
    "read_pgt",
]

#: ``--pose-source`` values: the dataset's ``pose.txt`` and the two pGT sets.
POSE_SOURCES = ("original", "dslam", "sfm")
#: The pose sets read from pGT files (``--pgt``).
PGT_SOURCES = ("dslam", "sfm")
PGT_COLUMNS = ("name", "qw", "qx", "qy", "qz", "tx", "ty", "tz", "f")
_NAME_RE = re.compile(r"^seq-(\d+)/frame-(\d+)\.color\.png$")
_DECIMALS = 10


@dataclass(frozen=True)
class PgtPose:
    """One line of a pGT file, converted to hgloc's camera-to-world pose.

    Attributes:
        name: the frame's name as the files write it (``seq-03/frame-000844.color.png``).
        seq: sequence number (``3`` for ``seq-03``).
        frame: frame number within the sequence.
        q: camera-to-world quaternion ``(w, x, y, z)``, ``w >= 0``.
        t: camera-to-world translation, the camera centre (metres).
        f: the RGB focal length in pixels.
        line: the line's number in the file, from 1.
    """

    name: str
    seq: int
    frame: int
    q: tuple[float, float, float, float]
    t: tuple[float, float, float]
    f: float
    line: int


def pgt_frame_name(seq: int, frame: int) -> str:
    """Return a frame's name as the pGT files write it (``seq-03/frame-000844.color.png``).

    Args:
        seq: sequence number.
        frame: frame number within the sequence.
    """
    return f"seq-{seq:02d}/frame-{frame:06d}.color.png"


def _fmt(v: float) -> str:
    return repr(round(float(v), _DECIMALS) + 0.0)


def format_pgt_line(seq: int, frame: int, q, t, f: float) -> str:
    r"""Return the pGT line (with ``\n``) of a camera-to-world pose ``q`` (4,), ``t`` (3,).

    The pose is inverted to the files' world-to-camera form; values to 10 decimals.

    Args:
        seq: sequence number.
        frame: frame number within the sequence.
        q: camera-to-world quaternion ``(w, x, y, z)``.
        t: camera-to-world translation, the camera centre (metres).
        f: the RGB focal length in pixels, written as the last column.
    """
    qi, ti = invert_pose(
        torch.as_tensor(q, dtype=torch.float64), torch.as_tensor(t, dtype=torch.float64)
    )
    values = [*qi.tolist(), *ti.tolist(), float(f)]
    return " ".join([pgt_frame_name(seq, frame), *map(_fmt, values)]) + "\n"


def _read_text(path: Path) -> str:
    return read_text_file(path, "pGT file")


def _parse_line(where: str, line: str) -> tuple[int, int, list[float]]:
    fields = line.split()
    if len(fields) != len(PGT_COLUMNS):
        raise DataError(f"{where}: expected 9 columns ({' '.join(PGT_COLUMNS)}), got {len(fields)}")
    m = _NAME_RE.match(fields[0])
    if m is None:
        raise DataError(
            f"{where}: expected a name like seq-03/frame-000844.color.png, got {fields[0]!r}"
        )
    vals = parse_numbers(fields[1:], where, PGT_COLUMNS[1:])
    norm = math.sqrt(sum(v * v for v in vals[:4]))
    if abs(norm - 1) > UNIT_TOLERANCE:
        raise DataError(
            f"{where}: quaternion norm is {norm:.6g}, not 1 (tolerance {UNIT_TOLERANCE:g})"
        )
    if vals[7] <= 0:
        raise DataError(f"{where}: focal length f must be positive, got {vals[7]:g}")
    return int(m.group(1)), int(m.group(2)), vals


def read_pgt(path: str | os.PathLike) -> dict[tuple[int, int], PgtPose]:
    """Return ``{(seq, frame): PgtPose}`` of a pGT file, poses inverted to camera-to-world.

    Args:
        path: a pGT file (``pgt/sfm/7scenes/chess_test.txt``).

    Raises:
        DataError: ``path:line: what is wrong`` (see the module docstring), or an unreadable
            file.
    """
    path = Path(path)
    rows: list[tuple[int, int, int, list[float]]] = []
    first: dict[tuple[int, int], int] = {}
    for n, raw in enumerate(_read_text(path).split("\n"), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        seq, frame, vals = _parse_line(f"{path}:{n}", line)
        if (seq, frame) in first:
            raise DataError(
                f"{path}:{n}: frame {pgt_frame_name(seq, frame)} listed twice (first on line "
                f"{first[seq, frame]})"
            )
        first[seq, frame] = n
        rows.append((seq, frame, n, vals))
    if not rows:
        return {}
    v = torch.tensor([r[3] for r in rows], dtype=torch.float64)
    q, t = invert_pose(canonical_quaternion(v[:, :4]), v[:, 4:7])
    return {
        (seq, frame): PgtPose(
            pgt_frame_name(seq, frame),
            seq,
            frame,
            tuple(q[i].tolist()),
            tuple(t[i].tolist()),
            float(v[i, 7]),
            n,
        )
        for i, (seq, frame, n, _) in enumerate(rows)
    }


def find_pgt_file(
    pgt: str | os.PathLike, source: str, scene: str, split: str, single: bool
) -> Path:
    """Return the pGT file of ``source``, ``scene`` and ``split`` under ``--pgt`` folder ``pgt``.

    ``pgt`` is the repository's ``pgt`` folder (``PGT/<source>/7scenes/<scene>_<split>.txt``)
    or, when only one pGT source is asked for (``single``), also a folder holding
    ``<scene>_<split>.txt`` directly.

    Args:
        pgt: the ``--pgt`` folder.
        source: the pose set, ``dslam`` or ``sfm`` (:data:`PGT_SOURCES`).
        scene: the 7-Scenes scene (``chess``).
        split: ``train`` or ``test``.
        single: only one pGT source is asked for, so ``PGT/<scene>_<split>.txt`` is tried too.

    Raises:
        DataError: no such file, naming every path tried.
    """
    pgt = Path(pgt)
    name = f"{scene}_{split}.txt"
    tried = [pgt / source / "7scenes" / name] + ([pgt / name] if single else [])
    for path in tried:
        if path.is_file():
            return path
    raise DataError(
        f"scene {scene!r}: no {source} pGT file for the {split} split: tried "
        + ", ".join(str(p) for p in tried)
    )
