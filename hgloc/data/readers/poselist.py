"""A plain pose list plus an image folder: ``name qw qx qy qz tx ty tz`` per image.

The file is hgloc's own pose list (camera-to-world: ``q`` rotates camera axes into the
world, ``t`` is the camera centre, metres), read strictly by
:func:`hgloc.data.readers.posefile.read_poses` (any bad line stops the run, whatever
``--on-error``). Images are ``--images DIR/<name>``, and a name must stay inside ``DIR`` (no
``..``, no absolute path, no symlink out of it: a :class:`~hgloc.core.errors.DataError`
naming the line); translations beyond :data:`~hgloc.data.readers.fields.MAX_POSITION_M` are
refused. The test split is chosen by ``--test-list`` or ``--test-glob``
(:func:`hgloc.data.readers.imagelist.select_test`), never interleaved.
"""

from __future__ import annotations

import contextlib
import math
import os
from pathlib import Path

from hgloc.core.errors import DataError
from hgloc.data.readers.access import FolderTree, check_scene_name
from hgloc.data.readers.imagelist import ImageListScene, split_rows
from hgloc.data.readers.posefile import read_pose_table
from hgloc.data.readers.registry import (
    FormatDescriptor,
    Selection,
    register_format,
    single_scene,
)

__all__ = ["POSES_FILE", "PoseListScene", "check_scale", "open_pose_list"]

#: The pose list ``--root`` is searched for when ``--poses`` is not given.
POSES_FILE = "poses.txt"


def check_scale(scale) -> float:
    """Return ``scale`` (metres per unit of the input's translations) as a float, checked.

    Args:
        scale: ``--scale``, metres per unit; None means 1 (the translations are metres).

    Raises:
        ValueError: a scale that is not a finite positive number.
    """
    if scale is None:
        return 1.0
    scale = float(scale)
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"--scale must be a positive number (metres per model unit), got {scale}")
    return scale


class PoseListScene(ImageListScene):
    """A scene from a pose list and an image folder."""

    dataset = "poses"
    layout = "folder"


def open_pose_list(
    poses: str | os.PathLike,
    images: str | os.PathLike,
    name: str | None = None,
    *,
    split: dict,
    scale: float | None = None,
) -> PoseListScene:
    """Return the scene of a pose list.

    Args:
        poses: the pose list file (``name qw qx qy qz tx ty tz`` per line, camera-to-world).
        images: the folder the names are relative to.
        name: scene name (default: the pose file's folder's name).
        split: ``{"test_list": FILE or None, "test_glob": PATTERN or None}``.
        scale: metres per unit of the file's translations (default 1).

    Raises:
        DataError: an unreadable or malformed pose list, a missing image folder, or a bad
            test split (see :func:`~hgloc.data.readers.imagelist.select_test`).
    """
    poses, images = Path(poses), Path(images)
    name = check_scene_name(name or poses.resolve().parent.name)
    if not images.is_dir():
        raise DataError(f"scene {name!r}: image folder {images} is not a folder (--images)")
    scale = check_scale(scale)
    names, q, t, lines = read_pose_table(poses, convention="cam_to_world")
    if not names:
        raise DataError(f"{poses}: holds no pose")
    wheres = [f"{poses}:{n}" for n in lines]
    rows = split_rows(
        names, q, t, split=split, scene=name, source=poses, scale=scale, wheres=wheres
    )
    scene = PoseListScene(poses, name, FolderTree(images, f"scene {name!r}: "), rows)
    scene.images = images
    return scene


def _detect(root: Path) -> list[str]:
    return [str(root / POSES_FILE)] if (root / POSES_FILE).is_file() else []


def _open_format(desc: FormatDescriptor, sel: Selection, stack: contextlib.ExitStack) -> list:
    """``prepare --format poses``: ``--poses`` (default ``ROOT/poses.txt``) and its images."""
    name = single_scene(sel.scenes, desc.name)
    if sel.poses is None and sel.root is None:
        raise DataError(f"--format {desc.name} needs --poses FILE --images DIR (or --root)")
    poses = sel.poses if sel.poses is not None else Path(sel.root) / POSES_FILE
    images = sel.images if sel.images is not None else Path(poses).parent / "images"
    split = {"test_list": sel.test_list, "test_glob": sel.test_glob}
    src = open_pose_list(poses, images, name, split=split, scale=sel.scale)
    return [stack.enter_context(src)]


register_format(
    FormatDescriptor(
        name="poses",
        title="pose list",
        what="a pose list (poses.txt beside images/)",
        open=_open_format,
        detect=_detect,
        order=3,
        options=frozenset({"poses", "images", "test_list", "test_glob", "scale"}),
        test_split=False,
    )
)
