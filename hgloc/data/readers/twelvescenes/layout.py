"""12-Scenes: the layout's facts and its text files (``info.txt``, ``split.txt``).

The rooms are read by :mod:`hgloc.data.readers.twelvescenes`; see its docstring for the
layout and the split rule.
"""

from __future__ import annotations

import math
import re

import numpy as np

from hgloc.core.errors import DataError

__all__ = [
    "ARCHIVES",
    "DATA_DIR",
    "FRAME_RE",
    "INFO_FILE",
    "KIND_OF",
    "MAX_FRAME",
    "ROOMS",
    "SPLIT_FILE",
    "color_from_depth",
    "format_info",
    "format_split",
    "frame_name",
    "parse_info",
    "parse_split",
    "scene_parts",
]

#: The rooms of each official archive ``<apt>.zip``; scenes are ``<apt>-<room>``.
ROOMS: dict[str, tuple[str, ...]] = {
    "apt1": ("kitchen", "living"),
    "apt2": ("bed", "kitchen", "living", "luke"),
    "office1": ("gates362", "gates381", "lounge", "manolis"),
    "office2": ("5a", "5b"),
}
ARCHIVES = tuple(f"{apt}.zip" for apt in ROOMS)
INFO_FILE, SPLIT_FILE, DATA_DIR = "info.txt", "split.txt", "data"
_SUFFIX = {"color": ".color.jpg", "depth": ".depth.png", "pose": ".pose.txt"}
KIND_OF = {"color.jpg": "color", "depth.png": "depth", "pose.txt": "pose"}
FRAME_RE = re.compile(r"^frame-(\d+)\.(color\.jpg|depth\.png|pose\.txt)$")
_SPLIT_RE = re.compile(
    r"^sequence(\d+)\s*\[frames=(\d+)\]\s*\[start=(\d+)\s*;\s*end=(\d+)\]$", re.IGNORECASE
)
MAX_FRAME = 2**31 - 1
_MAX_SIDE = 1 << 16
#: ``info.txt`` keys read: the image sizes and the 4x4 intrinsics (row by row).
_SIZES = ("m_colorWidth", "m_colorHeight", "m_depthWidth", "m_depthHeight")
_MATRICES = ("m_calibrationColorIntrinsic", "m_calibrationDepthIntrinsic")
_EXTRINSICS = ("m_calibrationColorExtrinsic", "m_calibrationDepthExtrinsic")


def frame_name(frame: int, kind: str = "color") -> str:
    """Return a frame's file name in its room, ``data/frame-000178.color.jpg`` (the benchmark's).

    Args:
        frame: frame number, counted over the room.
        kind: ``color``, ``depth`` or ``pose``.
    """
    return f"{DATA_DIR}/frame-{int(frame):06d}{_SUFFIX[kind]}"


def scene_parts(name: str) -> tuple[str, str] | None:
    """Return ``(apt, room)`` of a scene name ``<apt>-<room>``, or None when it is not one.

    Args:
        name: a scene name; it is split at the first ``-`` (``office2-5a``), and both parts
            must be non-empty.
    """
    apt, dash, room = str(name).partition("-")
    return (apt, room) if dash and apt and room else None


# -- info.txt and split.txt -------------------------------------------------------------------


def _numbers(value: str, at: str, count: int) -> list[float]:
    try:
        values = [float(v) for v in value.split()]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise DataError(f"{at}: expected {count} finite numbers, got {value!r}")
    return values


def _size(value: str, at: str) -> int:
    if not value.isdigit() or not 0 < int(value) <= _MAX_SIDE:
        raise DataError(f"{at}: expected a size of 1 to {_MAX_SIDE} pixels, got {value!r}")
    return int(value)


def _camera(m: list[float], width: int, height: int, at: str) -> dict:
    fx, cx, fy, cy = m[0], m[2], m[5], m[6]
    if fx <= 0 or fy <= 0:
        raise DataError(f"{at}: focal lengths fx={fx:g}, fy={fy:g} must be positive")
    return {"width": width, "height": height, "fx": fx, "fy": fy, "cx": cx, "cy": cy}


def parse_info(text: str, where: str = INFO_FILE) -> dict:
    """Return the cameras of an ``info.txt``, colour and depth.

    The result is ``{"color": {width, height, fx, fy, cx, cy}, "depth": {...}}`` (pixels)
    plus ``color_extrinsic``/``depth_extrinsic`` (4x4 lists) when given.

    Each non-blank line is ``key = value``; the intrinsic matrices are 16 numbers row by row
    (``fx = [0]``, ``cx = [2]``, ``fy = [5]``, ``cy = [6]``). Keys hgloc does not use are
    kept unread.

    Args:
        text: the file's text (a leading BOM is dropped).
        where: the file, for messages.

    Raises:
        DataError: naming ``where`` and the line: a line without ``=``, a key given twice, a
            missing size or intrinsic matrix, a size that is not 1 to 65536 pixels, a matrix
            of other than 16 finite numbers, or a focal length that is not positive.
    """
    found: dict[str, tuple[str, str]] = {}
    for lineno, raw in enumerate(text.lstrip("\ufeff").splitlines(), 1):
        if not raw.strip():
            continue
        key, eq, value = raw.partition("=")
        key, at = key.strip(), f"{where}:{lineno}"
        if not eq or not key:
            raise DataError(f"{at}: expected 'key = value', got {raw.strip()!r}")
        if key in found:
            raise DataError(f"{at}: {key} given twice (first on {found[key][1]})")
        found[key] = (value.strip(), at)
    missing = [k for k in (*_SIZES, *_MATRICES) if k not in found]
    if missing:
        raise DataError(f"{where}: lacks {', '.join(missing)}")
    w, h, dw, dh = (_size(*found[k]) for k in _SIZES)
    color, depth = (_numbers(*found[k], 16) for k in _MATRICES)
    info = {
        "color": _camera(color, w, h, found[_MATRICES[0]][1]),
        "depth": _camera(depth, dw, dh, found[_MATRICES[1]][1]),
    }
    for key, name in zip(_EXTRINSICS, ("color_extrinsic", "depth_extrinsic")):
        if key in found:
            m = _numbers(*found[key], 16)
            info[name] = [m[i : i + 4] for i in range(0, 16, 4)]
    return info


def color_from_depth(info: dict, where: str = INFO_FILE) -> np.ndarray:
    """Return the ``(4, 4)`` transform from the depth camera to the colour camera of a room.

    ``info`` is :func:`parse_info`'s. The real rooms' ``info.txt`` give identity
    ``m_calibrationColorExtrinsic`` and ``m_calibrationDepthExtrinsic``: the two cameras are
    taken as co-located, and the result is the identity. Neither the dataset nor its paper
    says what a non-identity one would mean (which camera to which, in which direction), so
    one is refused rather than guessed.

    Args:
        info: a room's cameras, as :func:`parse_info` returns them.
        where: the room's ``info.txt``, for messages.

    Raises:
        DataError: naming ``where`` (the room's ``info.txt``): an extrinsic that is not the
            identity.
    """
    for key, name in zip(_EXTRINSICS, ("color_extrinsic", "depth_extrinsic")):
        m = info.get(name)
        if m is not None and not np.allclose(
            np.asarray(m, dtype=np.float64), np.eye(4), rtol=0.0, atol=1e-6
        ):
            values = " ".join(f"{v:g}" for row in m for v in row)
            raise DataError(
                f"{where}: {key} is not the identity ({values}): the convention of "
                "12-Scenes' extrinsics (which camera to which, in which direction) is "
                "undocumented, so hgloc does not guess it and cannot register this room's "
                "depth to its colour camera (prepare it without --depth)"
            )
    return np.eye(4)


def format_info(K, image_size, depth_size=None) -> str:
    """Return the text of an ``info.txt`` for one colour camera (and its depth camera).

    Both extrinsics are the identity and ``m_depthShift`` is 1000 (millimetres).

    Args:
        K: the colour camera's ``(3, 3)`` intrinsics (pixels).
        image_size: ``(H, W)`` of the colour images.
        depth_size: ``(H, W)`` of the depth maps, whose intrinsics are ``K`` scaled to that
            size; None: the colour camera's size and intrinsics.
    """
    K = np.asarray(K, dtype=np.float64)
    (h, w), (dh, dw) = image_size, depth_size or image_size

    def matrix(sx: float, sy: float) -> str:
        m = np.eye(4)
        m[0, 0], m[0, 2], m[1, 1], m[1, 2] = K[0, 0] * sx, K[0, 2] * sx, K[1, 1] * sy, K[1, 2] * sy
        return " ".join(f"{v:.10g}" for v in m.flatten())

    eye = " ".join(f"{v:g}" for v in np.eye(4).flatten())
    lines = [
        ("m_versionNumber", "4"),
        ("m_sensorName", "hgloc synth"),
        ("m_colorWidth", w),
        ("m_colorHeight", h),
        ("m_depthWidth", dw),
        ("m_depthHeight", dh),
        ("m_depthShift", "1000"),
        ("m_calibrationColorIntrinsic", matrix(1.0, 1.0)),
        ("m_calibrationColorExtrinsic", eye),
        ("m_calibrationDepthIntrinsic", matrix(dw / w, dh / h)),
        ("m_calibrationDepthExtrinsic", eye),
    ]
    return "".join(f"{k} = {v}\n" for k, v in lines)


def format_split(test_frames: int, total: int) -> str:
    """Return a ``split.txt``: ``sequence0`` the first ``test_frames``, ``sequence1`` the rest.

    Args:
        test_frames: how many frames, first in order, are the test split.
        total: how many frames the room has; no ``sequence1`` line when none is left.
    """
    lines = [f"sequence0 [frames={test_frames}]  [start=0 ; end={test_frames - 1}]"]
    if total > test_frames:
        lines.append(
            f"sequence1 [frames={total - test_frames}]  [start={test_frames} ; end={total - 1}]"
        )
    return "".join(f"{line}\n" for line in lines)


def parse_split(text: str, where: str = SPLIT_FILE) -> tuple[int, int]:
    """Return ``(sequence, N)`` of a ``split.txt``: its first line's sequence and frame count.

    The first ``N`` frames are the test split. Every non-blank line must be
    ``sequenceK [frames=F]  [start=S ; end=E]`` with ``F = E - S + 1``, the first starting
    at 0 and each next one where the last ended.

    Args:
        text: the file's text (a leading BOM is dropped).
        where: the file, for messages.

    Raises:
        DataError: naming ``where`` and the line, for a line that is not of that form or
            does not fit; or a file that lists no sequence.
    """
    first, expected = None, 0
    for lineno, raw in enumerate(text.lstrip("\ufeff").splitlines(), 1):
        if not raw.strip():
            continue
        at = f"{where}:{lineno}"
        m = _SPLIT_RE.match(raw.strip())
        if m is None:
            raise DataError(
                f"{at}: expected 'sequenceK [frames=F]  [start=S ; end=E]', got {raw.strip()!r}"
            )
        seq, frames, start, end = (int(g) for g in m.groups())
        if frames < 1 or start != expected or end - start + 1 != frames or end > MAX_FRAME:
            raise DataError(
                f"{at}: frames={frames}, start={start}, end={end} do not fit (expected start="
                f"{expected} and frames = end - start + 1 >= 1)"
            )
        expected = end + 1
        first = first or (seq, frames)
    if first is None:
        raise DataError(f"{where}: lists no sequence")
    return first
