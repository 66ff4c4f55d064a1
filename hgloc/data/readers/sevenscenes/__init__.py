"""Microsoft 7-Scenes, from extracted folders or the official archives read in place.

Layout of one scene as downloaded and extracted::

    ROOT/<scene>/TrainSplit.txt          lines "sequence1", "sequence2", ...
    ROOT/<scene>/TestSplit.txt
    ROOT/<scene>/seq-01/frame-000000.color.png   640x480 RGB
    ROOT/<scene>/seq-01/frame-000000.depth.png   640x480 uint16 millimetres, 0/65535 invalid
    ROOT/<scene>/seq-01/frame-000000.pose.txt    4x4 world_from_cam, "%.7e"-style values

or, as the official archives: ``ROOT/<scene>.zip`` holding ``<scene>/TrainSplit.txt``,
``<scene>/TestSplit.txt`` and one ``<scene>/seq-XX.zip`` per sequence.

This package's entry points are :func:`find_scenes` and :func:`open_scene`; the formats and
facts are in :mod:`~hgloc.data.readers.sevenscenes.layout`, the two ways of reading a scene in
:mod:`~hgloc.data.readers.sevenscenes.folders` and :mod:`~hgloc.data.readers.sevenscenes.zips`.
"""

from __future__ import annotations

import os
from pathlib import Path

from hgloc.core.errors import DataError
from hgloc.data.readers.access import check_scene_name, find_scene_names
from hgloc.data.readers.registry import FormatDescriptor, register_format
from hgloc.data.readers.sevenscenes.folders import FolderScene, is_scene_dir
from hgloc.data.readers.sevenscenes.layout import SevenScenesSource
from hgloc.data.readers.sevenscenes.zips import ZipScene, is_scene_zip

__all__ = ["find_scenes", "open_scene"]


def find_scenes(root: str | os.PathLike) -> list[str]:
    """Return the sorted names of every scene under ``root``.

    A scene is a folder ``ROOT/<name>/`` or an archive ``ROOT/<name>.zip`` holding a
    ``TrainSplit.txt`` or ``TestSplit.txt``; any name is accepted, not only the seven. A
    ``root`` that is itself a scene folder gives its own name. An archive that cannot be read
    is listed so that opening it reports the problem.

    Args:
        root: the dataset folder (or one scene's folder).

    Raises:
        DataError: ``root`` is not a folder.
    """
    # An archive that cannot be read (is_scene_zip gives None) is listed, so that opening
    # it reports the problem.
    return find_scene_names(root, "7-Scenes", is_scene_dir, lambda p: is_scene_zip(p) is not False)


def open_scene(root: str | os.PathLike, name: str) -> SevenScenesSource:
    """Return the :class:`SevenScenesSource` of scene ``name`` under ``root``.

    The extracted folder ``ROOT/<name>/`` is preferred over the archive ``ROOT/<name>.zip``;
    a ``root`` that is itself the scene's folder (named ``name``) is taken first.

    Args:
        root: the dataset folder.
        name: the scene's name, a single path component (``chess``).

    Raises:
        DataError: no such scene, or an archive that cannot be opened.
    """
    root = Path(root)
    check_scene_name(name)
    if is_scene_dir(root) and root.resolve().name == name:
        return FolderScene(root, name)
    if (root / name).is_dir() and is_scene_dir(root / name):
        return FolderScene(root / name, name)
    if (root / f"{name}.zip").is_file():
        return ZipScene(root / f"{name}.zip", name)
    found = find_scenes(root) if root.is_dir() else []
    raise DataError(
        f"scene {name!r} not found in {root} (expected {root / name}/ or {root / name}.zip "
        f"with TrainSplit.txt/TestSplit.txt; found: {', '.join(found) or 'no scene'})"
    )


register_format(
    FormatDescriptor(
        name="7scenes",
        title="7-Scenes",
        what="7-Scenes scenes (TrainSplit.txt/TestSplit.txt)",
        markers=("TrainSplit.txt", "TestSplit.txt"),
        find_scenes=find_scenes,
        open_scene=open_scene,
        missing="folders <scene>/ or archives <scene>.zip holding TrainSplit.txt and TestSplit.txt",
        order=0,
        options=frozenset({"depth"}),
        has_depth=True,
        depth_camera="kinect",
        pgt=True,
        paper=True,
        truth=("original", "dslam"),
        synth_zip="nested-zip",
    )
)
