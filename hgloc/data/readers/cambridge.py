"""Cambridge Landmarks (Kendall et al., PoseNet, ICCV 2015): text format and dataset reader.

Layout of one scene as downloaded (``<Scene>.zip`` holding ``<Scene>/``) or extracted::

    ROOT/<Scene>/dataset_train.txt     header lines, then "seqN/frameXXXXX.png X Y Z W P Q R"
    ROOT/<Scene>/dataset_test.txt
    ROOT/<Scene>/seqN/frameXXXXX.png   1920x1080 video frames (plus videos, an NVM model...)

``X Y Z`` is the camera centre in world coordinates (metres); ``W P Q R`` the unit
quaternion ``(w, x, y, z)`` of the **world-to-camera** rotation, as VisualSFM's NVM model
stores it. hgloc's camera-to-world orientation is its conjugate and ``t = (X, Y, Z)``
(:func:`to_pose`; the evidence is in ``docs/data-format.md``).

Reading is tolerant of what the real files contain (the exact header lines of
:data:`HEADER`, or none; blank lines; CRLF; a BOM) and strict about the rest: any other line
that does not parse as a row (a typo in the first row is not taken for a header), an image
name that is not a relative path inside the scene (``../x.png``, ``/abs.png``), a quaternion
whose norm is off 1 by more than :data:`UNIT_TOLERANCE`, a non-finite value, a camera centre
farther than :data:`MAX_POSITION_M` from the origin (GreatCourt's
``dataset_train.txt`` has one such row) or a name listed twice is a problem of that line:
a :class:`~hgloc.core.errors.DataError` naming the file and line, or, with ``--on-error skip``,
a ``skipped`` entry of the manifest.
"""

from __future__ import annotations

import math
import os
import zipfile
from collections.abc import Iterable
from pathlib import Path

from hgloc.core.errors import DataError
from hgloc.data.readers.access import (
    Archive,
    FolderTree,
    ZipTree,
    check_image_name,
    check_scene_name,
    clean_member,
    find_scene_names,
    zip_prefix,
)
from hgloc.data.readers.fields import MAX_POSITION_M, parse_numbers
from hgloc.data.readers.imagelist import ImageListScene, Row, canonical_qt
from hgloc.data.readers.registry import FormatDescriptor, register_format

__all__ = [
    "HEADER",
    "MAX_POSITION_M",
    "SCENES",
    "SPLIT_FILES",
    "UNIT_TOLERANCE",
    "CambridgeScene",
    "find_scenes",
    "format_dataset",
    "from_pose",
    "open_scene",
    "parse_dataset",
    "to_pose",
]

#: The six scenes of the official release.
SCENES = ("GreatCourt", "KingsCollege", "OldHospital", "ShopFacade", "StMarysChurch", "Street")
SPLIT_FILES = {"train": "dataset_train.txt", "test": "dataset_test.txt"}
#: The header lines of the official files (a blank line follows them).
HEADER = ("Visual Landmark Dataset V1", "ImageFile, Camera Position [X Y Z W P Q R]")
#: Largest accepted ``| ||q|| - 1 |`` (as :data:`hgloc.data.readers.posefile.UNIT_TOLERANCE`); the
#: files print 6 decimals, so real rows are off by ~1e-6.
UNIT_TOLERANCE = 1e-3
# MAX_POSITION_M (hgloc.data.readers.fields, re-exported): the largest accepted distance of
# a camera centre from the origin in any axis, metres (10 km); the scenes span at most a few
# hundred metres around their model's origin.
_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def to_pose(centre, q_world_to_cam) -> tuple[float, ...]:
    """Return hgloc's camera-to-world ``(qw, qx, qy, qz, tx, ty, tz)`` of a Cambridge row.

    The orientation is the conjugate of the row's world-to-camera quaternion (normalised,
    ``w >= 0``); the translation is the camera centre itself.

    Args:
        centre: the row's ``X Y Z``, the camera centre in world coordinates (metres).
        q_world_to_cam: the row's ``W P Q R``, the w-first quaternion of the world-to-camera
            rotation.
    """
    w, x, y, z = (float(v) for v in q_world_to_cam)
    return canonical_qt((w, -x, -y, -z), centre)


def from_pose(q_cam_to_world, t) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Return a Cambridge row's ``(centre (3,), world-to-camera q (4,))`` of an hgloc pose.

    The inverse of :func:`to_pose` (the quaternion is conjugated, not normalised).

    Args:
        q_cam_to_world: hgloc's camera-to-world quaternion ``(w, x, y, z)``.
        t: hgloc's camera-to-world translation (the camera centre, metres).
    """
    w, x, y, z = (float(v) for v in q_cam_to_world)
    return tuple(float(v) for v in t), (w, -x, -y, -z)


def format_dataset(rows: Iterable, decimals: int = 6, newline: str = "\n") -> str:
    """Return the text of a ``dataset_*.txt`` for rows ``(name, centre (3,), q_w2c (4,))``.

    The official files print 6 decimals; ``hgloc synth`` writes 10 so that a round trip
    through the file is exact to ~1e-10. The :data:`HEADER` lines and a blank line come
    first.

    Args:
        rows: ``(name, centre, q_w2c)`` per image: its name relative to the scene, the camera
            centre (metres) and the world-to-camera quaternion ``(w, x, y, z)``, as
            :func:`from_pose` gives them.
        decimals: digits after the decimal point of every value.
        newline: the line ending, also after the last line (LF by default; CRLF as Windows
            files have it).
    """
    lines = [*HEADER, ""]
    for name, centre, q in rows:
        values = [*centre, *q]
        lines.append(" ".join([name, *(f"{float(v):.{decimals}f}" for v in values)]))
    return newline.join(lines) + newline


def _is_data_line(first: str) -> bool:
    return first.lower().endswith(_IMAGE_SUFFIXES)


def parse_dataset(
    text: str, where: str = "dataset file", file: str | None = None
) -> tuple[list[Row], list[tuple]]:
    """Return ``(rows, problems)`` of a ``dataset_*.txt``'s text.

    Header lines are recognised only as the exact lines of :data:`HEADER` (surrounding
    whitespace aside) before the first data row, and may be missing; blank lines are
    skipped. Every other line is a data row ``image X Y Z W P Q R``, and one that does not
    parse (a first field that does not name a ``.png``/``.jpg`` image, a wrong count, ...) is
    a problem of that line: a typo in the first row is never taken for a header.

    Args:
        text: the file's text (a leading BOM is dropped; CRLF line ends are read too).
        where: the file as messages name it (its path, or ``ARCHIVE:member``).
        file: the short name the manifest's ``skipped`` entries give (``dataset_train.txt``);
            None: the last part of ``where``.

    Returns:
        ``rows``, one :class:`~hgloc.data.readers.imagelist.Row` per good line with hgloc's
        camera-to-world pose (:func:`to_pose`), in file order; ``problems``, one
        ``(DataError, "file:line")`` pair per bad line, the error naming ``where``, the line
        and what is wrong.
    """
    rows: list[Row] = []
    problems: list[tuple] = []
    first_line: dict[str, int] = {}
    data_started = False
    fname = file or Path(where).name
    for lineno, raw in enumerate(text.lstrip("\ufeff").splitlines(), 1):
        line = raw.strip()
        if not line:
            continue
        at = f"{where}:{lineno}"
        if line in HEADER and not data_started:
            continue
        data_started = True
        try:
            row = _parse_row(line.split(), line, at)
            if row.name in first_line:
                raise DataError(
                    f"{at}: {row.name!r} is listed twice (first on line {first_line[row.name]})"
                )
        except DataError as err:
            problems.append((err, f"{fname}:{lineno}"))
            continue
        first_line[row.name] = lineno
        rows.append(row)
    return rows, problems


def _parse_row(fields: list[str], line: str, at: str) -> Row:
    if not _is_data_line(fields[0]):
        known = " / ".join(repr(h) for h in HEADER)
        raise DataError(
            f"{at}: not a data line (image X Y Z W P Q R, the image a .png or .jpg name) nor "
            f"a header line ({known}): {line!r}"
        )
    if len(fields) != 8:
        raise DataError(
            f"{at}: expected 8 values (image X Y Z W P Q R), got {len(fields)}: "
            f"{' '.join(fields)!r}"
        )
    name = check_image_name(fields[0].replace("\\", "/"), at)
    values = parse_numbers(fields[1:], at, "XYZWPQR")
    centre, q = values[:3], values[3:]
    norm = math.sqrt(sum(v * v for v in q))
    if abs(norm - 1) > UNIT_TOLERANCE:
        raise DataError(
            f"{at}: quaternion W P Q R has norm {norm:.6g}, not 1 (tolerance {UNIT_TOLERANCE:g})"
        )
    if max(abs(v) for v in centre) > MAX_POSITION_M:
        raise DataError(
            f"{at}: camera centre {' '.join(fields[1:4])} is more than {MAX_POSITION_M:g} m from "
            "the origin: not a plausible position (--on-error skip leaves the row out)"
        )
    return Row(name, to_pose(centre, q), at)


class CambridgeScene(ImageListScene):
    """One Cambridge Landmarks scene, from a folder or the official archive, read in place."""

    dataset = "cambridge"

    def __init__(self, path: Path, name: str, tree):
        """Read both split files of the scene; the images are read later.

        Args:
            path: the scene's folder or archive, as the manifest names the source.
            name: scene name.
            tree: a ``FolderTree`` or ``ZipTree`` over the scene's files, whose root holds
                ``dataset_train.txt`` and ``dataset_test.txt``.

        Raises:
            DataError: a missing split file, or an image listed in both splits.
        """
        label = f"scene {name!r}: "
        rows, bad = {}, {}
        for split, fname in SPLIT_FILES.items():
            text = tree.read_text(fname)
            if text is None:
                raise DataError(f"{label}missing split file {tree.describe(fname)}")
            rows[split], bad[split] = parse_dataset(text, tree.describe(fname), fname)
        super().__init__(path, name, tree, rows, bad)
        self.layout = tree.layout


def _is_scene_dir(path: Path) -> bool:
    return any((path / f).is_file() for f in SPLIT_FILES.values())


def _archive_prefix(path: Path) -> str | None | bool:
    """Return the folder inside a Cambridge archive that holds the split files (``""``: root).

    None when the archive is not a Cambridge scene (:func:`zip_prefix`), False when it cannot
    be read.
    """
    try:
        with zipfile.ZipFile(path) as z:
            names = [clean_member(n) for n in z.namelist()]
    except (OSError, zipfile.BadZipFile, ValueError):
        return False
    return zip_prefix(names, path.stem, SPLIT_FILES.values())


def is_scene_zip(path: Path) -> bool | None:
    """Return whether an archive is a Cambridge scene, None when it cannot be read.

    Args:
        path: a ``.zip`` file; it is a scene when it holds a split file at its root or in one
            top-level folder.
    """
    prefix = _archive_prefix(path)
    return None if prefix is False else prefix is not None


def find_scenes(root: str | os.PathLike) -> list[str]:
    """Return the sorted names of the Cambridge scenes under ``root``.

    A scene is a folder ``ROOT/<Scene>/`` or an archive ``ROOT/<Scene>.zip`` holding
    ``dataset_train.txt`` or ``dataset_test.txt`` (any name, not only the six); a ``root``
    that is itself a scene folder gives its own name.

    Args:
        root: the dataset folder (or one scene's folder).

    Raises:
        DataError: ``root`` is not a folder.
    """
    return find_scene_names(root, "Cambridge Landmarks", _is_scene_dir, is_scene_zip)


def open_scene(root: str | os.PathLike, name: str) -> CambridgeScene:
    """Return scene ``name`` under ``root``: folder ``ROOT/<name>/``, else ``ROOT/<name>.zip``.

    A ``root`` that is itself the scene's folder (named ``name``) is taken first.

    Args:
        root: the dataset folder.
        name: the scene's name, a single path component (``KingsCollege``).

    Raises:
        DataError: no such scene, an archive that cannot be opened, or a missing split file.
    """
    root = Path(root)
    check_scene_name(name)
    label = f"scene {name!r}: "
    for folder in ((root,) if root.resolve().name == name else ()) + (root / name,):
        if folder.is_dir() and _is_scene_dir(folder):
            return CambridgeScene(folder, name, FolderTree(folder, label))
    archive = root / f"{name}.zip"
    if archive.is_file():
        prefix = _archive_prefix(archive)
        if prefix is False:
            Archive(archive, label).zip()  # raises, saying why
        if prefix is None:
            raise DataError(f"{archive}: no dataset_train.txt or dataset_test.txt in the archive")
        return CambridgeScene(archive, name, ZipTree(archive, prefix, label))
    found = find_scenes(root) if root.is_dir() else []
    raise DataError(
        f"scene {name!r} not found in {root} (expected {root / name}/ or {root / name}.zip "
        f"with dataset_train.txt/dataset_test.txt; found: {', '.join(found) or 'no scene'})"
    )


register_format(
    FormatDescriptor(
        name="cambridge",
        title="Cambridge Landmarks",
        what="Cambridge Landmarks scenes (dataset_train.txt/dataset_test.txt)",
        markers=tuple(SPLIT_FILES.values()),
        find_scenes=find_scenes,
        open_scene=open_scene,
        missing="folders <Scene>/ or archives <Scene>.zip holding dataset_train.txt and "
        "dataset_test.txt",
        order=1,
        synth_zip="zip",
    )
)
