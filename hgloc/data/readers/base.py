"""What ``prepare`` reads, whatever the dataset: one scene's frames, their files and poses.

Every reader (:mod:`~hgloc.data.readers.sevenscenes`, :mod:`~hgloc.data.readers.cambridge`,
:mod:`~hgloc.data.readers.colmap`, :mod:`~hgloc.data.readers.poselist`,
:mod:`~hgloc.data.readers.twelvescenes`) returns a :class:`SceneSource`:
it lists the frames of a split (:meth:`SceneSource.list_split`) as :class:`FrameRecord`
objects, reads their files and gives their camera-to-world pose
(:meth:`SceneSource.camera_pose`). Problems found while listing go through
:class:`Problems`, which raises them (``--on-error fail``) or records them as the
manifest's ``skipped`` entries (``--on-error skip``).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from hgloc.core.errors import DataError

__all__ = ["SPLITS", "FrameRecord", "Listing", "Problems", "SceneSource"]

#: The splits every prepared scene has, in order.
SPLITS = ("train", "test")
KINDS = ("color", "depth", "pose")


@dataclass(frozen=True)
class FrameRecord:
    """One frame of a scene: where its files are and a stamp of their identity.

    Attributes:
        scene: scene name.
        split: ``train`` or ``test``.
        seq: sequence number (``1`` for 7-Scenes' ``seq-01``, Cambridge's ``seq1``).
        frame: frame number within the sequence.
        color, depth, pose: the file's name relative to the scene (its member name in an
            archive); ``None`` when the file is absent (or, for ``pose``, when the pose is
            given inline as ``qt``).
        stamp: per file ``size:mtime_ns`` (folders) or ``size:crc32`` (zips), ``-`` when
            absent; it changes when a file changes and feeds the shard fingerprint.
        qt: the camera-to-world pose given by a pose table (Cambridge's ``dataset_*.txt``, a
            COLMAP model, a pose list) as 7 float64 values ``qw qx qy qz tx ty tz`` (``w >=
            0``), or None when a pose file is read per frame (7-Scenes).
    """

    scene: str
    split: str
    seq: int
    frame: int
    color: str | None
    depth: str | None
    pose: str | None
    stamp: tuple[str, str, str]
    qt: tuple[float, ...] | None = None

    def name(self, kind: str) -> str:
        """Return the file name of ``kind`` of this frame, for messages.

        Args:
            kind: ``color``, ``depth`` or ``pose``.

        Returns:
            The name relative to the scene, or ``seq S frame F (kind)`` when the frame has no
            such file (an absent file, an inline pose).
        """
        return getattr(self, kind) or f"seq {self.seq} frame {self.frame} ({kind})"


class Listing(NamedTuple):
    """The frames of one split, in order, and the sequence numbers the split names."""

    records: list[FrameRecord]
    sequences: list[int]


class Problems:
    """Listing problems: raised at once (``fail``) or kept as ``skipped`` entries (``skip``)."""

    def __init__(self, on_error: str = "fail"):
        """Start with no recorded problems.

        Args:
            on_error: ``fail`` raises each problem as it is reported; anything else (``skip``,
                the CLI's ``--on-error``) records it in ``entries``.
        """
        self.on_error = on_error
        self.entries: list[dict] = []

    def report(self, error: DataError, split: str, seq, frame, file: str) -> None:
        """Raise ``error`` (``fail``), or record ``{split, seq, frame, file, reason}``.

        Args:
            error: the problem; raised as it is, or recorded as its message (``reason``).
            split: ``train`` or ``test``.
            seq: the sequence number, or None when the problem concerns no single sequence.
            frame: the frame number, or None when the problem concerns no single frame.
            file: the file (or ``file:line``) at fault, as the entry's ``file``.
        """
        if self.on_error == "fail":
            raise error
        self.entries.append(
            {"split": split, "seq": seq, "frame": frame, "file": file, "reason": str(error)}
        )


class SceneSource(abc.ABC):
    """One scene of some dataset, as ``prepare`` reads it (see the module docstring).

    Handles are opened lazily and per process: a source can be pickled (to worker processes)
    and is reopened there; no file handle crosses a process boundary.

    Attributes:
        dataset: the name of its format's descriptor (``7scenes``, ``cambridge``, ``colmap``,
            ``poses``, ``12scenes``; :mod:`hgloc.data.readers.registry`), the manifest's.
        layout: how the files are stored (``folder``, ``zip``), the manifest's ``source.layout``.
        units: the unit of translations, ``m`` or ``model units`` (the manifest's).
    """

    dataset = ""
    layout = ""
    units = "m"

    def __init__(self, path: Path, name: str):
        """Remember where the scene is; nothing is opened yet.

        Args:
            path: the scene's folder or archive.
            name: the scene's name (it names ``--out/<name>`` and appears in messages).
        """
        self.path = Path(path)
        self.name = name
        self._pid = None

    def __repr__(self) -> str:
        """Return ``ClassName('path', 'name')``."""
        return f"{type(self).__name__}({str(self.path)!r}, {self.name!r})"

    def __getstate__(self) -> dict:
        """Return the state to pickle, with every open handle dropped (reopened on use)."""
        state = self.__dict__.copy()
        for key in self._handle_keys():
            state[key] = None
        state["_pid"] = None
        return state

    def _handle_keys(self) -> tuple[str, ...]:
        return ()

    def __enter__(self) -> SceneSource:
        """Return the source itself; leaving the ``with`` block closes its handles."""
        return self

    def __exit__(self, *exc) -> None:
        """Close the source's handles (:meth:`close`); an exception propagates."""
        self.close()

    def close(self) -> None:  # noqa: B027 - a no-op for layouts without handles
        """Close any open file handles (they are reopened on the next read)."""

    # -- implemented by each dataset ------------------------------------------------------
    @abc.abstractmethod
    def list_split(self, split: str, problems: Problems) -> Listing:
        """Return the frames of ``split`` in order (sequence, then frame number).

        Problems that concern single frames or sequences go to ``problems``; problems with
        the scene as a whole (a missing split file) raise :class:`DataError`.

        Args:
            split: ``train`` or ``test`` (:data:`SPLITS`).
            problems: where per-frame and per-sequence problems are reported.
        """

    @abc.abstractmethod
    def read(self, rec: FrameRecord, kind: str) -> bytes:
        """Return the raw bytes of ``kind`` (``color``, ``depth``, ``pose``) of frame ``rec``.

        Args:
            rec: a frame listed by :meth:`list_split`.
            kind: ``color``, ``depth`` or ``pose``.
        """

    @abc.abstractmethod
    def describe(self, rec: FrameRecord | None = None, kind: str = "color", name: str = "") -> str:
        """Return a user-facing location of a file of this scene, for messages.

        Args:
            rec: the frame whose file is meant, or None to name ``name`` instead.
            kind: which file of ``rec``: ``color``, ``depth`` or ``pose``.
            name: a file or folder name relative to the scene, used when ``rec`` is None.
        """

    def camera_pose(self, rec: FrameRecord) -> tuple[np.ndarray, np.ndarray]:
        """Return the camera-to-world pose ``(q (4,), t (3,))`` float64 of ``rec`` (``w >= 0``).

        The default returns the inline pose ``rec.qt``; datasets with per-frame pose files
        override it.

        Args:
            rec: a frame listed by :meth:`list_split`.

        Raises:
            DataError: naming the file, when the pose cannot be read.
        """
        if rec.qt is None:
            raise DataError(f"scene {self.name!r}: no pose for {self.describe(rec)}")
        qt = np.asarray(rec.qt, dtype=np.float64)
        return qt[:4].copy(), qt[4:].copy()

    def first_record(self) -> FrameRecord | None:
        """Return the first frame of the scene (train first), or None when listing fails."""
        for split in SPLITS:
            try:
                recs = self.list_split(split, Problems("skip")).records
            except DataError:
                return None
            if recs:
                return recs[0]
        return None

    # -- shared -------------------------------------------------------------------------
    def _require(self, rec: FrameRecord, kind: str) -> bytes:
        if getattr(rec, kind) is None:
            raise DataError(f"scene {self.name!r}: missing file {self.describe(rec, kind)}")
        return self.read(rec, kind)

    def read_color(self, rec: FrameRecord) -> bytes:
        """Return the encoded bytes (PNG, JPEG) of the colour image of ``rec``.

        Args:
            rec: a frame listed by :meth:`list_split`.

        Raises:
            DataError: naming the file, when the frame has none or it cannot be read.
        """
        return self._require(rec, "color")

    def read_depth(self, rec: FrameRecord) -> bytes:
        """Return the PNG bytes of the depth image of ``rec``.

        Args:
            rec: a frame listed by :meth:`list_split`.

        Raises:
            DataError: naming the file, when the frame has none or it cannot be read.
        """
        return self._require(rec, "depth")
