"""Scenes given as a table of image names with poses (Cambridge Landmarks, COLMAP, pose lists).

What the three have in common: an image folder (or archive) read through a
:class:`~hgloc.data.readers.access.Tree`, a pose per image name read up front, and frame numbers
derived from the names (:func:`number_names`). COLMAP models and pose lists have no split
of their own: :func:`select_test` takes it from ``--test-list`` or ``--test-glob``.
"""

from __future__ import annotations

import fnmatch
import re
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from hgloc.core.errors import DataError
from hgloc.data.readers.access import Tree, check_image_name
from hgloc.data.readers.base import SPLITS, FrameRecord, Listing, Problems, SceneSource
from hgloc.data.readers.fields import check_position

__all__ = [
    "NO_SPLIT",
    "ImageListScene",
    "Row",
    "canonical_qt",
    "number_names",
    "select_test",
    "split_rows",
]

_DIGITS = re.compile(r"(\d+)\D*$")
_INT32 = 2**31 - 1

#: Why there is no default test split for COLMAP models and pose lists.
NO_SPLIT = (
    "name the test images with --test-list FILE (one image name a line) or --test-glob "
    "PATTERN (e.g. 'query/*'); hgloc never splits a reconstruction by itself, because "
    "neighbouring frames of a video are nearly the same image: an interleaved split would "
    "leak test views into training"
)


class Row(NamedTuple):
    """One image of a pose table: its name, its pose (7 floats, or None) and where it is."""

    name: str
    qt: tuple[float, ...]
    where: str  # "dataset_train.txt:12", for messages


def canonical_qt(q, t) -> tuple[float, ...]:
    """Return ``(qw, qx, qy, qz, tx, ty, tz)`` floats with ``q`` normalised and ``w >= 0``.

    Args:
        q: a w-first quaternion ``(w, x, y, z)`` of any non-zero norm.
        t: the translation, 3 values, kept as they are.
    """
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    return tuple(float(v) for v in q) + tuple(float(v) for v in np.asarray(t, np.float64))


def _number(keys: Sequence[str], start: int) -> dict[str, int]:
    """Return a number per key: the last digits of its stem, or else its sorted position.

    The digits are used when they tell every key apart (and fit in int32); otherwise every
    key gets its position in sorted order counted from ``start``.
    """
    found = {k: _DIGITS.search(Path(k).stem) for k in keys}
    nums = {k: int(m.group(1)) for k, m in found.items() if m}
    if len(nums) == len(keys) and len(set(nums.values())) == len(keys):
        if max(nums.values(), default=0) <= _INT32:
            return nums
    return {k: i + start for i, k in enumerate(sorted(keys))}


def number_names(names: Iterable[str]) -> dict[str, tuple[int, int]]:
    """Return ``{name: (seq, frame)}`` for image names (``seq3/frame00012.png`` -> ``(3, 12)``).

    The sequence is the image's folder: the last number in the folder names when it tells
    every folder apart, else the folder's position (from 1) in sorted order. Images at the
    top level are sequence 0 (one more than the largest when a folder is numbered 0). The
    frame is the last number in the file names (without extension) of its folder when it
    tells them apart, else the position (from 0) in sorted order. So Cambridge's
    ``seqN/frameXXXXX.png`` keep their numbers, and any other naming still gets unique,
    stable numbers (what ``--val auto`` and the shards' ``seq``/``frame`` need).

    Args:
        names: image names relative to the image folder, ``/``-separated (of both splits;
            a repeated name counts once).
    """
    folders: dict[str, list[str]] = {}
    for name in dict.fromkeys(names):
        head, _, base = name.rpartition("/")
        folders.setdefault(head, []).append(base)
    seqs = _number([f for f in folders if f], start=1)
    if "" in folders:
        seqs[""] = max(seqs.values()) + 1 if 0 in seqs.values() else 0
    out = {}
    for head, bases in folders.items():
        frames = _number(bases, start=0)
        for b in bases:
            out[f"{head}/{b}" if head else b] = (seqs[head], frames[b])
    return out


def select_test(
    names: Sequence[str], test_list=None, test_glob: str | None = None, where: str = "scene"
) -> set[str]:
    """Return the names of the test images, chosen by a list file or a glob pattern.

    Args:
        names: every image name of the scene.
        test_list: a file with one image name a line (blank lines and ``#`` comments skipped).
        test_glob: an ``fnmatch`` pattern over the names (``query/*``; ``*`` crosses ``/``).
        where: names the scene in messages.

    Raises:
        DataError: neither or both given (:data:`NO_SPLIT`), a listed name that is not an
            image of the scene, a pattern that matches nothing, or every image chosen.
    """
    if test_list is None and test_glob is None:
        raise DataError(f"{where}: no test split: {NO_SPLIT}")
    if test_list is not None and test_glob is not None:
        raise DataError(f"{where}: give --test-list or --test-glob, not both")
    known = set(names)
    if test_list is not None:
        path = Path(test_list)
        try:
            text = path.read_text(encoding="utf-8-sig")
        except OSError as err:
            raise DataError(f"--test-list {path}: cannot read: {err.strerror or err}") from None
        chosen, first_line = [], {}
        for lineno, raw in enumerate(text.lstrip("\ufeff").splitlines(), 1):
            n = raw.strip()
            if not n or n.startswith("#"):
                continue
            if n in first_line:
                raise DataError(
                    f"--test-list {path}:{lineno}: {n!r} is listed twice (first on line "
                    f"{first_line[n]})"
                )
            first_line[n] = lineno
            chosen.append(n)
        missing = [n for n in chosen if n not in known]
        if missing:
            more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
            raise DataError(
                f"--test-list {path}: {', '.join(map(repr, missing[:3]))}{more} "
                f"not among the {len(known)} images of {where}"
            )
        test = set(chosen)
        what = f"--test-list {path}"
    else:
        test = {n for n in names if fnmatch.fnmatchcase(n, test_glob)}
        what = f"--test-glob {test_glob!r}"
    if not test:
        raise DataError(f"{what} chooses no image of {where}")
    if test == known:
        raise DataError(f"{what} chooses every image of {where}: nothing is left to train on")
    return test


def split_rows(
    names, q, t, *, split: dict, scene: str, source, scale: float = 1.0, wheres=None
) -> dict:
    """Return ``{"train": [Row, ...], "test": [...]}`` of a table with no split of its own.

    The test images are chosen by ``split`` (``{"test_list": FILE or None, "test_glob":
    PATTERN or None}``, see :func:`select_test`); poses are made canonical
    (:func:`canonical_qt`) with the translations times ``scale``; each row names
    ``wheres[i]`` (file and line; default ``source:name``) in messages. Used by the COLMAP
    and pose-list readers.

    Args:
        names: the table's image names, in table order.
        q: ``(N, 4)`` camera-to-world quaternions ``(w, x, y, z)``, one per name, any sign and
            norm (they are normalised).
        t: ``(N, 3)`` camera-to-world translations in the table's units.
        split: ``{"test_list": FILE or None, "test_glob": PATTERN or None}``.
        scene: the scene name, for messages.
        source: the table's file, naming rows in messages when ``wheres`` is None.
        scale: metres per table unit; translations are multiplied by it (1: unchanged).
        wheres: per name, where it is (``images.txt:12``), or None for ``source:name``.

    Raises:
        DataError: naming the file and line, for an image name that is not a relative path
            inside the image folder, a name listed twice, or a translation farther than
            :data:`~hgloc.data.readers.fields.MAX_POSITION_M` from the origin; or a bad
            test split (:func:`select_test`).
    """
    wheres = list(wheres) if wheres is not None else [f"{source}:{n}" for n in names]
    first: dict[str, str] = {}
    for n, where in zip(names, wheres):
        check_image_name(n, where)
        if n in first:
            raise DataError(f"{where}: image {n!r} is listed twice (first at {first[n]})")
        first[n] = where
    test = select_test(names, split.get("test_list"), split.get("test_glob"), f"scene {scene!r}")
    q, t = np.asarray(q, np.float64), np.asarray(t, np.float64)
    rows: dict[str, list[Row]] = {"train": [], "test": []}
    for i, n in enumerate(names):
        check_position(t[i] * scale, wheres[i], "translation")
        row = Row(n, canonical_qt(q[i], t[i] * scale), wheres[i])
        rows["test" if n in test else "train"].append(row)
    return rows


class ImageListScene(SceneSource):
    """A scene whose poses come from a table and whose images are files of a :class:`Tree`."""

    named = True  # the manifest lists image names (they are not implied by seq/frame)

    def __init__(self, path, name: str, tree: Tree, rows: dict, bad: dict | None = None):
        """Build the scene from its rows, already parsed.

        Args:
            path: what the manifest names as the source (a folder, archive, model or pose file).
            name: scene name.
            tree: where the images are, by the table's names.
            rows: ``{split: [Row, ...]}``; a split left out has no rows.
            bad: ``{split: [(DataError, file), ...]}``: table lines that could not be read; they
                go to ``problems`` on listing (raised, or skipped with ``--on-error skip``).
                None: no such line.

        Raises:
            DataError: an image listed in both splits.
        """
        super().__init__(Path(path), name)
        self.tree = tree
        self.rows = {split: list(rows.get(split, [])) for split in SPLITS}
        self.bad = {split: list((bad or {}).get(split, [])) for split in SPLITS}
        both = {r.name for r in self.rows["train"]} & {r.name for r in self.rows["test"]}
        if both:
            first = sorted(both)[0]
            raise DataError(
                f"scene {name!r}: {len(both)} image(s) in both the train and the test split, "
                f"e.g. {first!r}"
            )
        self.numbers = number_names(r.name for split in SPLITS for r in self.rows[split])

    def close(self) -> None:
        """Close the image tree's handles (they reopen on the next read)."""
        self.tree.close()

    def list_split(self, split: str, problems: Problems) -> Listing:
        """Return the rows of ``split`` as frames, sorted by (sequence, frame) number.

        The table lines that could not be read, and names the tree refuses
        (:meth:`Tree.check`), go to ``problems``; an image missing from the tree is still
        listed (stamp ``-``), and fails when it is read.

        Args:
            split: ``train`` or ``test``.
            problems: where bad lines and refused names are reported.
        """
        for err, file in self.bad[split]:
            problems.report(err, split, None, None, file)
        recs = []
        for row in self.rows[split]:
            try:
                self.tree.check(row.name)  # no name, no symlink out of the image folder
            except DataError as err:
                problems.report(DataError(f"{row.where}: {err}"), split, None, None, row.where)
                continue
            seq, frame = self.numbers[row.name]
            stamp = self.tree.stamp(row.name) or "-"
            recs.append(
                FrameRecord(
                    self.name, split, seq, frame, row.name, None, None, (stamp, "-", "-"), qt=row.qt
                )
            )
        recs.sort(key=lambda r: (r.seq, r.frame))
        return Listing(recs, sorted({r.seq for r in recs}))

    def read(self, rec, kind):
        """Return the bytes of the image of ``rec``: these scenes have no other file.

        Args:
            rec: a frame listed by :meth:`list_split`.
            kind: ``color``; any other kind raises :class:`DataError`.
        """
        if kind != "color":
            raise DataError(f"scene {self.name!r}: {self.dataset} has no {kind} files")
        return self.tree.read(rec.color)

    def describe(self, rec=None, kind="color", name=""):
        """Return the location of the image of ``rec`` (or of ``name``) in the tree.

        Args:
            rec: the frame whose image is meant, or None to name ``name`` instead.
            kind: ignored: a frame's only file is its image.
            name: a name relative to the tree, used when ``rec`` is None.
        """
        return self.tree.describe(rec.color if rec is not None else name)
