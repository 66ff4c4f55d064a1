"""``prepare --format``: which dataset a folder holds, and opening its scenes.

- ``7scenes``: :mod:`hgloc.data.readers.sevenscenes` (``TrainSplit.txt``/``TestSplit.txt``);
- ``cambridge``: :mod:`hgloc.data.readers.cambridge` (``dataset_train.txt``/``dataset_test.txt``);
- ``colmap``: :mod:`hgloc.data.readers.colmap` (``sparse/0`` with ``cameras``/``images`` files);
- ``poses``: :mod:`hgloc.data.readers.poselist` (``poses.txt`` and ``images/``, or ``--poses``);
- ``12scenes``: :mod:`hgloc.data.readers.twelvescenes` (``<apt>/<room>/split.txt``, ``<apt>.zip``).

Light to import: the readers are imported when a scene is opened.
"""

from __future__ import annotations

import contextlib
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

from hgloc.data.readers import cambridge, sevenscenes, twelvescenes
from hgloc.data.readers.access import check_scene_name, clean_member, zip_prefix
from hgloc.data.readers.colmap import find_model, open_model
from hgloc.data.readers.poselist import POSES_FILE, open_pose_list
from hgloc.errors import DataError

__all__ = ["FORMATS", "Selection", "check_options", "detect_format", "open_sources"]

#: ``--format`` values.
FORMATS = ("7scenes", "cambridge", "colmap", "poses", "12scenes")
_WHAT = {
    "7scenes": "7-Scenes scenes (TrainSplit.txt/TestSplit.txt)",
    "cambridge": "Cambridge Landmarks scenes (dataset_train.txt/dataset_test.txt)",
    "colmap": "a COLMAP model (sparse/0 with cameras and images files)",
    "poses": "a pose list (poses.txt beside images/)",
    "12scenes": "12-Scenes rooms (<apt>/<room>/split.txt, <apt>.zip)",
}
_MARKERS = {
    "7scenes": ("TrainSplit.txt", "TestSplit.txt"),
    "cambridge": ("dataset_train.txt", "dataset_test.txt"),
}


@dataclass(frozen=True)
class Selection:
    """What picks the scenes of a run besides the format (``prepare``'s input options)."""

    root: Path | None = None
    scenes: tuple[str, ...] | None = None
    poses: Path | None = None
    images: Path | None = None
    test_list: Path | None = None
    test_glob: str | None = None
    scale: float | None = None


def _zip_kind(path: Path) -> str | None:
    """Return ``7scenes``/``cambridge`` for an archive of that dataset, ``""`` for neither,
    None when it cannot be read."""

    try:
        with zipfile.ZipFile(path) as z:
            names = [clean_member(n) for n in z.namelist()]
    except (OSError, zipfile.BadZipFile, ValueError):
        return None
    for fmt, markers in _MARKERS.items():
        if zip_prefix(names, path.stem, markers) is not None:
            return fmt
    return ""


def _is_dir_of(path: Path, fmt: str) -> bool:
    return any((path / m).is_file() for m in _MARKERS[fmt])


def _scan(root: Path) -> tuple[dict[str, list[str]], list[str]]:
    """Return ``({format: [what was found]}, [unreadable archives])`` of a folder."""
    found: dict[str, list[str]] = {}
    broken: list[str] = []
    for fmt in _MARKERS:
        if _is_dir_of(root, fmt):
            found.setdefault(fmt, []).append(root.name)
    if not found:
        for entry in sorted(root.iterdir()):
            if entry.is_dir():
                for fmt in _MARKERS:
                    if _is_dir_of(entry, fmt):
                        found.setdefault(fmt, []).append(entry.name)
            elif entry.is_file() and entry.suffix.lower() == ".zip":
                kind = _zip_kind(entry)
                if kind is None:
                    broken.append(entry.name)
                elif kind:
                    found.setdefault(kind, []).append(entry.stem)

    if find_model(root) is not None:
        found["colmap"] = [str(find_model(root))]
    if (root / "poses.txt").is_file():
        found["poses"] = [str(root / "poses.txt")]
    rooms = twelvescenes.find_scenes(root)
    if rooms:
        found["12scenes"] = rooms
    return found, broken


def detect_format(root: str | os.PathLike | None, poses: str | os.PathLike | None = None) -> str:
    """Return the format of ``root`` (``prepare`` without ``--format``).

    ``--poses FILE`` means ``poses``. Otherwise the folder (or its entries) is matched
    against every format; exactly one must match.

    Raises:
        DataError: no folder, nothing recognised (unreadable archives are named), or more than
            one format (the message names the candidates and the ``--format`` to pass).
    """
    if poses is not None:
        return "poses"
    if root is None:
        raise DataError(
            "no input: pass --root FOLDER (7-Scenes, Cambridge Landmarks, a COLMAP project), "
            "or --poses FILE --images DIR for a pose list"
        )
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"--root {root} is not a folder")
    found, broken = _scan(root)
    kinds = [f for f in FORMATS if f in found]
    if len(kinds) == 1:
        return kinds[0]
    if kinds:
        what = "; ".join(f"{_WHAT[f]}: {', '.join(found[f])}" for f in kinds)
        raise DataError(
            f"{root} holds more than one kind of dataset ({what}); pass "
            f"--format {'|'.join(kinds)} to say which to prepare"
        )
    expected = "; ".join(_WHAT.values())
    extra = f"; unreadable archives: {', '.join(broken)}" if broken else ""
    raise DataError(f"no dataset recognised in {root}: expected {expected}{extra}")


def check_options(fmt: str, **given) -> None:
    """Reject options ``fmt`` does not take (``depth=True``, ``scale=2.0``...) before any work.

    Raises:
        ValueError: ``--FLAG does not apply to --format FMT: why``.
    """
    takes = {
        "7scenes": {"depth"},
        "cambridge": set(),
        "colmap": {"images", "test_list", "test_glob", "scale"},
        "poses": {"poses", "images", "test_list", "test_glob", "scale"},
        "12scenes": {"depth"},
    }[fmt]
    for key, value in given.items():
        if value not in (None, False) and key not in takes:
            flag = "--" + key.replace("_", "-")
            why = {
                "depth": "only 7-Scenes and 12-Scenes have depth maps",
                "test_list": "its split comes from the dataset's own files",
                "test_glob": "its split comes from the dataset's own files",
                "scale": "its poses are in metres",
            }.get(key, f"it applies to {'/'.join(f for f in takes) or 'other formats'}")
            raise ValueError(f"{flag} does not apply to --format {fmt}: {why}")


def _names(found: list[str], scenes, root, what: str) -> list[str]:
    names = list(found) if scenes is None else list(dict.fromkeys(scenes))
    unknown = [s for s in names if s not in found]
    if unknown:
        raise DataError(
            f"scene(s) {', '.join(unknown)} not found in {root} (found: {', '.join(found)})"
        )
    return names


def _single(scenes, fmt: str) -> str | None:
    if scenes and len(scenes) > 1:
        raise ValueError(f"--format {fmt} prepares one scene: give at most one --scenes name")
    return scenes[0] if scenes else None


def open_sources(fmt: str, sel: Selection, stack: contextlib.ExitStack) -> list:
    """Return the opened :class:`~hgloc.data.readers.base.SceneSource` of every selected scene.

    Each is entered into ``stack`` (closed with it).

    Raises:
        DataError: no scene, an unknown scene name, or unreadable input.
        HglocError: ``colmap`` without pycolmap.
    """
    split = {"test_list": sel.test_list, "test_glob": sel.test_glob}
    for scene in sel.scenes or ():  # each names the output folder --out/<scene>
        check_scene_name(scene, "--scenes")
    if fmt == "12scenes":
        return _twelvescenes(sel, stack)
    if fmt in ("7scenes", "cambridge"):
        reader = sevenscenes if fmt == "7scenes" else cambridge
        if sel.root is None:
            raise DataError(f"--format {fmt} needs --root FOLDER")
        if fmt == "7scenes":
            found = reader.find_scenes(sel.root)
            if not found:
                raise DataError(
                    f"no 7-Scenes scene in {sel.root}: expected folders <scene>/ or archives "
                    "<scene>.zip holding TrainSplit.txt and TestSplit.txt"
                )
        else:
            found = reader.find_scenes(sel.root)
            if not found:
                raise DataError(
                    f"no Cambridge Landmarks scene in {sel.root}: expected folders <Scene>/ or "
                    "archives <Scene>.zip holding dataset_train.txt and dataset_test.txt"
                )
        names = _names(found, sel.scenes, sel.root, fmt)
        return [stack.enter_context(reader.open_scene(sel.root, n)) for n in names]
    name = _single(sel.scenes, fmt)
    if fmt == "colmap":
        if sel.root is None:
            raise DataError("--format colmap needs --root (the project or model folder)")
        src = open_model(sel.root, name, images=sel.images, split=split, scale=sel.scale)
    elif fmt == "poses":
        if sel.poses is None and sel.root is None:
            raise DataError("--format poses needs --poses FILE --images DIR (or --root)")
        poses = sel.poses if sel.poses is not None else Path(sel.root) / POSES_FILE
        images = sel.images if sel.images is not None else Path(poses).parent / "images"
        src = open_pose_list(poses, images, name, split=split, scale=sel.scale)
    else:
        raise ValueError(f"unknown format {fmt!r}: expected one of {', '.join(FORMATS)}")
    return [stack.enter_context(src)]


def _twelvescenes(sel: Selection, stack: contextlib.ExitStack) -> list:
    if sel.root is None:
        raise DataError("--format 12scenes needs --root FOLDER")
    found = twelvescenes.find_scenes(sel.root)
    if not found:
        raise DataError(
            f"no 12-Scenes room in {sel.root}: expected archives <apt>.zip or folders "
            "<apt>/<room>/ holding split.txt and info.txt (rooms are named <apt>-<room>)"
        )
    names = _names(found, sel.scenes, sel.root, "12scenes")
    return [stack.enter_context(twelvescenes.open_scene(sel.root, n)) for n in names]
