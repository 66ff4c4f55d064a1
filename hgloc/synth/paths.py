"""Recorded camera paths: ``hgloc synth --trajectory`` renders the room along real poses.

The synthetic room's own paths (:mod:`hgloc.synth.trajectories`) are hand-made loops. The
test sequences of real 7-Scenes are separate recordings of the same room, so rendering the
room along a real scene's train and test paths gives the real coverage gap between them.
:func:`read_path` reads such a path from any pose file hgloc reads and :func:`fit_room`
places the room around it.

Sequences come from the ``seq-XX/`` (or Cambridge's ``seqX/``) prefix of the image names,
frame numbers from the last number of the file name (``seq-03/frame-000844.color.png`` is
frame 844 of sequence 3), so the synthetic scene's files carry the recorded names and a
pose file of the recording scores the synthetic test split by name.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from hgloc.core.errors import DataError
from hgloc.data.readers.fields import read_text_file
from hgloc.data.readers.pgt import PGT_COLUMNS, read_pgt
from hgloc.data.readers.posefile import read_poses
from hgloc.data.readers.sevenscenes.folders import is_scene_dir
from hgloc.data.readers.sevenscenes.layout import (
    SPLIT_FILES,
    frame_stem,
    parse_pose,
    parse_split,
    sequence_dirname,
)
from hgloc.geometry import pose_to_matrix
from hgloc.synth.room import DEFAULT_ROOM, Room

__all__ = ["PATH_CONVENTIONS", "CameraPath", "fit_room", "path_convention", "read_path"]

#: ``--trajectory-convention``: ``auto`` reads a 9-column visloc/pGT list
#: (``name q t f``) as world-to-camera and anything else as hgloc's camera-to-world lists.
PATH_CONVENTIONS = ("auto", "cam_to_world", "world_to_cam")
_NAME_RE = re.compile(r"(?:^|/)seq-?(\d+)/(?:.*/)?[^/]*?(\d+)\D*$")
#: Free space kept between the outermost cameras and the walls, metres.
WALL_MARGIN_M = 1.0
#: Boxes closer than this to a camera centre are left out of the room, metres.
CAMERA_CLEARANCE_M = 0.3
#: Height of the cameras' median above the floor (a hand-held camera), metres.
EYE_HEIGHT_M = 1.3
#: Weight of the image-down axes in the up estimate (:func:`_up_direction`): small enough
#: that many cameras' x axes decide (a bias of a fraction of a degree), large enough to
#: decide where the x axes leave up ambiguous.
UP_PRIOR = 0.01


@dataclass(frozen=True)
class CameraPath:
    """One sequence of a recorded path.

    Attributes:
        seq: sequence number.
        frames: frame numbers, ascending.
        world_from_cam: ``(N, 4, 4)`` float64 camera-to-world poses, in the file's world.
    """

    seq: int
    frames: tuple[int, ...]
    world_from_cam: torch.Tensor


def _columns(path: Path) -> int:
    for line in read_text_file(path, "trajectory").lstrip("\ufeff").splitlines():
        if line.strip() and not line.lstrip().startswith("#"):
            return len(line.split())
    raise DataError(f"{path}: no poses in the trajectory file")


def path_convention(path: str | os.PathLike, convention: str = "auto") -> str:
    """Return the convention :func:`read_path` reads ``path`` in, ``auto`` resolved.

    The result is ``cam_to_world`` or ``world_to_cam``. ``auto`` takes a 9-column visloc/pGT
    list as world-to-camera, a scene folder and any other pose file as camera-to-world.

    Args:
        path: a pose file or a 7-Scenes scene folder.
        convention: ``auto``, or the convention to return as it is.

    Raises:
        DataError: ``auto`` for a file with no poses (or that cannot be read).
    """
    path = Path(path)
    if convention != "auto":
        return convention
    if path.is_file() and _columns(path) == len(PGT_COLUMNS):
        return "world_to_cam"
    return "cam_to_world"


def _from_scene_dir(path: Path, split: str) -> dict[int, tuple[list[int], list[np.ndarray]]]:
    """Read the ``split`` sequences of a 7-Scenes scene folder: frame numbers and poses."""
    split_file = path / SPLIT_FILES[split]
    seqs = parse_split(read_text_file(split_file, "split file"), str(split_file))
    out = {}
    for seq in seqs:
        folder = path / sequence_dirname(seq)
        stems = sorted(folder.glob("frame-*.pose.txt"))
        if not stems:
            raise DataError(f"{folder}: no frame-XXXXXX.pose.txt files (listed in {split_file})")
        frames, poses = [], []
        for pose_file in stems:
            number = int(pose_file.name[len("frame-") : -len(".pose.txt")])
            if pose_file.name != f"{frame_stem(number)}.pose.txt":
                continue
            frames.append(number)
            poses.append(parse_pose(read_text_file(pose_file, "pose file"), str(pose_file)))
        out[seq] = (frames, poses)
    return out


def _from_file(path: Path, convention: str) -> dict[int, tuple[list[int], list[np.ndarray]]]:
    """Read a pose file: ``{seq: (frame numbers, camera-to-world 4x4 poses)}``."""
    if _columns(path) == len(PGT_COLUMNS) and convention in ("auto", "world_to_cam"):
        table = read_pgt(path)  # visloc/pGT: world-to-camera, inverted on reading
        items = [(f"seq-{s:02d}/frame-{f:06d}", p.q, p.t) for (s, f), p in table.items()]
        names = [n for n, _, _ in items]
        q = torch.stack([torch.as_tensor(v, dtype=torch.float64) for _, v, _ in items])
        t = torch.stack([torch.as_tensor(v, dtype=torch.float64) for _, _, v in items])
    else:
        names, q, t = read_poses(path, "cam_to_world" if convention == "auto" else convention)
    T = pose_to_matrix(q.double(), t.double()).numpy()
    out: dict[int, tuple[list[int], list[np.ndarray]]] = {}
    seen: dict[tuple[int, int], str] = {}
    for name, pose in zip(names, T):
        m = _NAME_RE.search(name.replace("\\", "/"))
        if m is None:
            raise DataError(
                f"{path}: image {name!r} does not name its sequence and frame "
                "(expected seq-XX/frame-XXXXXX..., as 7-Scenes, or seqX/frameXXXXX..., as Cambridge)"
            )
        key = (int(m.group(1)), int(m.group(2)))
        if key in seen:
            raise DataError(
                f"{path}: {name!r} and {seen[key]!r} are the same frame {key[1]} of "
                f"sequence {key[0]}"
            )
        seen[key] = name
        frames, poses = out.setdefault(key[0], ([], []))
        frames.append(key[1])
        poses.append(pose)
    return out


def read_path(
    path: str | os.PathLike, split: str = "train", convention: str = "auto", every: int = 1
) -> dict[int, CameraPath]:
    """Return the camera path of a pose file or 7-Scenes scene folder, per sequence.

    Args:
        path: a pose file (a pose list ``name qw qx qy qz tx ty tz`` as txt/csv/jsonl, a
            visloc/COLMAP world-to-camera list with or without the focal column, such as the
            pGT files of ``tsattler/visloc_pseudo_gt_limitations``) or a 7-Scenes scene
            folder (its ``seq-XX/frame-XXXXXX.pose.txt`` of the sequences ``split`` lists).
        split: ``train`` or ``test``: which split file of a scene folder is read (a pose
            file is read whole).
        convention: one of :data:`PATH_CONVENTIONS` (pose files only).
        every: keep every ``every``-th frame of each sequence (the first, then every N-th).

    Returns:
        ``{seq: CameraPath}``, frames ascending.

    Raises:
        DataError: an unreadable or malformed file (named with its line), a name without a
            sequence and frame number, a frame listed twice, an empty path.
        ValueError: a bad ``split``, ``convention`` or ``every``.
    """
    if split not in SPLIT_FILES:
        raise ValueError(f"split must be train or test, got {split!r}")
    if convention not in PATH_CONVENTIONS:
        raise ValueError(
            f"convention must be one of {', '.join(PATH_CONVENTIONS)}, got {convention!r}"
        )
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"every must be an integer >= 1, got {every!r}")
    path = Path(path)
    if path.is_dir():
        if not is_scene_dir(path):
            raise DataError(
                f"{path}: a folder trajectory must be a 7-Scenes scene folder "
                "(TrainSplit.txt, TestSplit.txt, seq-XX/)"
            )
        raw = _from_scene_dir(path, split)
    elif path.is_file():
        raw = _from_file(path, convention)
    else:
        raise DataError(f"{path}: no such trajectory file or folder")
    paths = {}
    for seq in sorted(raw):
        frames, poses = raw[seq]
        order = np.argsort(frames, kind="stable")[::every]
        T = torch.from_numpy(np.stack([poses[i] for i in order]).astype(np.float64))
        paths[seq] = CameraPath(seq, tuple(int(frames[i]) for i in order), T)
    if not paths:
        raise DataError(f"{path}: no poses in the trajectory")
    return paths


def _up_direction(world_from_cam: torch.Tensor) -> np.ndarray:
    """Return the world's estimated up direction (unit ``(3,)``) from camera orientations.

    A hand-held camera's x axis (image right) stays close to horizontal whatever it looks
    at, so up is the direction most nearly perpendicular to all of them, and its y axis
    (image down) points roughly down: up minimises ``sum (x . u)^2 - w sum (y . u)^2``
    (:data:`UP_PRIOR` ``w``), the eigenvector of the smallest eigenvalue of
    ``sum x x^T - w sum y y^T``, its sign against the mean image-down axis. With many
    cameras looking many ways the x axes decide (robust to pitch, unlike the mean y axis);
    with few, or all looking one way (one train and one test camera), a small roll leaves
    the x axes nearly parallel and their common perpendicular arbitrary: the y axes decide.
    """
    R = world_from_cam[:, :3, :3].numpy()
    x, y = R[:, :, 0], R[:, :, 1]
    _, vectors = np.linalg.eigh(x.T @ x - UP_PRIOR * (y.T @ y))
    up = vectors[:, 0]
    return -up if float(up @ y.mean(axis=0)) > 0 else up


def fit_room(world_from_cam) -> tuple[torch.Tensor, Room]:
    """Place the synthetic room around cameras: ``(room_from_world (4, 4), room)``.

    ``room_from_world`` is rigid (metres stay metres): its z axis is the cameras' up
    (:func:`_up_direction`), x the long horizontal axis of the camera centres (principal
    axis), the origin below their centre. The room is the default one
    (:data:`~hgloc.synth.room.DEFAULT_ROOM`) resized to hold every camera with
    :data:`WALL_MARGIN_M` to spare horizontally (never smaller than the default 4 x 3 m),
    its floor :data:`EYE_HEIGHT_M` below the median camera height (lower if a camera would
    be closer than 0.4 m to it), its ceiling at least 2.6 m up and 0.4 m above every camera;
    object boxes closer than :data:`CAMERA_CLEARANCE_M` to a camera are left out.

    Args:
        world_from_cam: ``(N, 4, 4)`` camera-to-world poses (all splits).
    """
    T = torch.as_tensor(world_from_cam, dtype=torch.float64).reshape(-1, 4, 4)
    up = _up_direction(T)
    c = T[:, :3, 3].numpy()
    flat = c - np.outer(c @ up, up)
    flat = flat - flat.mean(axis=0)
    _, _, vt = np.linalg.svd(flat, full_matrices=False)
    x = vt[0] - (vt[0] @ up) * up
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(up, x), up])  # rows: room axes in world coordinates
    local = c @ R.T
    lo, hi = local.min(axis=0), local.max(axis=0)
    centre = (lo + hi) / 2
    half = np.maximum((hi[:2] - lo[:2]) / 2 + WALL_MARGIN_M, np.asarray(DEFAULT_ROOM.bounds[1][:2]))
    floor = min(float(np.median(local[:, 2])) - EYE_HEIGHT_M, float(lo[2]) - 0.4)
    ceiling = max(floor + DEFAULT_ROOM.bounds[1][2], float(hi[2]) + 0.4)
    room_from_world = np.eye(4)
    room_from_world[:3, :3] = R
    room_from_world[:3, 3] = -np.array([centre[0], centre[1], floor])  # p_room = R p - offset
    bounds = ((-half[0], -half[1], 0.0), (half[0], half[1], ceiling - floor))
    cams = local - np.array([centre[0], centre[1], floor])
    room = DEFAULT_ROOM.resized(bounds).clear_of(cams, CAMERA_CLEARANCE_M)
    return torch.from_numpy(room_from_world), room
