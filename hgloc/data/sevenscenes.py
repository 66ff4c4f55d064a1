"""Microsoft 7-Scenes: file formats, scene facts and (below) the dataset reader.

``decode_color`` / ``decode_depth`` live in :mod:`hgloc.data.images` (re-exported here),
``SceneSource`` in :mod:`hgloc.data.scene`; archive access in :mod:`hgloc.data.sources`.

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

import abc
import os
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hgloc.data import scene as _scene
from hgloc.data.images import decode_color, decode_depth
from hgloc.data.scene import Listing, Problems, SceneSource
from hgloc.data.sources import clean_member, find_scene_names, zip_prefix
from hgloc.errors import DataError

__all__ = [
    "KINECT_INTRINSICS",
    "SCENES",
    "SPLIT_FILES",
    "FolderScene",
    "FrameRecord",
    "SceneSource",
    "SevenScenesSource",
    "decode_color",
    "decode_depth",
    "find_scenes",
    "format_pose",
    "format_split",
    "frame_stem",
    "open_scene",
    "parse_pose",
    "parse_split",
    "sequence_dirname",
]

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
    """Return the validated 4x4 float64 matrix of a pose file's text.

    The matrix is checked by :func:`hgloc.geometry.check_pose_matrix`, the validation that
    :func:`hgloc.geometry.matrix_to_pose` applies too (imported here, so that the format
    primitives of this module need no torch until a pose is parsed).

    Raises:
        ValueError: naming ``name``, when the text does not hold exactly 16 numbers or they
            fail :func:`~hgloc.geometry.check_pose_matrix` (non-finite values, a last row
            other than ``0 0 0 1``, or a rotation block that is not a rotation).
    """
    from hgloc.geometry import check_pose_matrix

    try:
        values = [float(tok) for tok in text.split()]
    except ValueError as err:
        raise ValueError(f"{name}: malformed pose file ({err})") from None
    if len(values) != 16:
        raise ValueError(f"{name}: malformed pose file: expected 16 values, found {len(values)}")
    T = np.array(values, dtype=np.float64).reshape(4, 4)
    try:
        check_pose_matrix(T)
    except ValueError as err:
        raise ValueError(f"{name}: malformed pose file: {err}") from None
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


# --------------------------------------------------------------------------------------
# Reader: scenes from extracted folders or from the official zip archives, read in place.
# --------------------------------------------------------------------------------------

KINDS = _scene.KINDS
_SUFFIX = {"color": ".color.png", "depth": ".depth.png", "pose": ".pose.txt"}
_FRAME_RE = re.compile(r"^frame-(\d+)\.(color\.png|depth\.png|pose\.txt)$")
_KIND_OF = {"color.png": "color", "depth.png": "depth", "pose.txt": "pose"}


@dataclass(frozen=True)
class FrameRecord(_scene.FrameRecord):
    """A 7-Scenes frame (see :class:`hgloc.data.scene.FrameRecord`); absent files are named
    as the dataset would name them (``seq-01/frame-000007.pose.txt``)."""

    def name(self, kind: str) -> str:
        return (
            getattr(self, kind)
            or f"{sequence_dirname(self.seq)}/{frame_stem(self.frame)}{_SUFFIX[kind]}"
        )


def _group_frames(names, where: str) -> dict[int, dict[str, str]]:
    """Return ``{frame: {kind: name}}`` from ``(basename, full name)`` pairs."""
    frames: dict[int, dict[str, str]] = {}
    for base, full in names:
        m = _FRAME_RE.match(base)
        if m is None:
            continue
        kind = _KIND_OF[m.group(2)]
        entry = frames.setdefault(int(m.group(1)), {})
        if kind in entry:
            raise DataError(
                f"{where}: two files for frame {m.group(1)} {kind}: {entry[kind]!r}, {full!r}"
            )
        entry[kind] = full
    return frames


class SevenScenesSource(SceneSource):
    """One 7-Scenes scene, from a folder or an official archive (see :func:`open_scene`)."""

    dataset = "7scenes"

    # -- implemented by each layout -----------------------------------------------------
    @abc.abstractmethod
    def _read_text(self, name: str) -> str | None:
        """Return the text of a top-level file of the scene, or None when it is absent."""

    @abc.abstractmethod
    def _sequence_files(self, seq: int) -> tuple[dict[int, dict[str, str]], dict[str, str]]:
        """Return ``({frame: {kind: name}}, {name: stamp})`` of one sequence."""

    @abc.abstractmethod
    def has_sequence(self, seq: int) -> bool:
        """Return whether sequence ``seq`` is present."""

    # -- shared -------------------------------------------------------------------------
    def split_sequences(self, split: str) -> list[int]:
        """Return the sequence numbers of ``split`` (``train``/``test``) from its split file."""
        if split not in SPLIT_FILES:
            raise ValueError(f"split must be one of {sorted(SPLIT_FILES)}, got {split!r}")
        fname = SPLIT_FILES[split]
        text = self._read_text(fname)
        where = self.describe(name=fname)
        if text is None:
            raise DataError(f"scene {self.name!r}: missing split file {where}")
        try:
            return parse_split(text, where)
        except ValueError as err:
            raise DataError(f"scene {self.name!r}: {err}") from None

    def sequence_frames(self, seq: int, split: str) -> list[FrameRecord]:
        """Return the frames of sequence ``seq``, ordered by frame number.

        Raises:
            DataError: the sequence is missing, its archive is broken, or it holds no frame.
        """
        if not self.has_sequence(seq):
            raise DataError(
                f"scene {self.name!r}: sequence {seq} listed in {SPLIT_FILES[split]} is missing: "
                f"{self.describe(name=sequence_dirname(seq))}"
            )
        frames, stamps = self._sequence_files(seq)
        if not frames:
            raise DataError(
                f"scene {self.name!r}: no frame-XXXXXX files in {self.describe(name=sequence_dirname(seq))}"
            )
        recs = []
        for frame in sorted(frames):
            files = frames[frame]
            names = tuple(files.get(k) for k in KINDS)
            stamp = tuple(stamps.get(n, "-") if n else "-" for n in names)
            recs.append(FrameRecord(self.name, split, seq, frame, *names, stamp))
        return recs

    def frames(self, split: str) -> list[FrameRecord]:
        """Return every frame of ``split``, ordered by sequence then frame number."""
        return [
            r
            for seq in sorted(self.split_sequences(split))
            for r in self.sequence_frames(seq, split)
        ]

    def list_split(self, split: str, problems: Problems) -> Listing:
        """Return the frames of ``split``; a missing or broken sequence goes to ``problems``."""
        seqs = sorted(set(self.split_sequences(split)))
        recs: list[FrameRecord] = []
        for seq in seqs:
            try:
                recs.extend(self.sequence_frames(seq, split))
            except DataError as err:
                problems.report(err, split, seq, None, sequence_dirname(seq))
        return Listing(recs, seqs)

    def first_record(self) -> FrameRecord | None:
        for split in _scene.SPLITS:
            try:
                for seq in sorted(set(self.split_sequences(split))):
                    recs = self.sequence_frames(seq, split)
                    if recs:
                        return recs[0]
            except DataError:
                return None
        return None

    def read_pose(self, rec: FrameRecord) -> np.ndarray:
        """Return the 4x4 float64 ``world_from_cam`` matrix of ``rec``.

        Raises:
            DataError: naming the file, when it is missing or :func:`parse_pose` rejects it
                (not 16 numbers, or a matrix that fails
                :func:`hgloc.geometry.check_pose_matrix`).
        """
        where = self.describe(rec, "pose")
        data = self._require(rec, "pose")
        try:
            return parse_pose(data.decode("ascii", errors="replace"), where)
        except ValueError as err:
            raise DataError(f"scene {self.name!r}: {err}") from None

    def camera_pose(self, rec: FrameRecord) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(q, t)`` float64 of the pose file (projected onto a rotation, ``w >= 0``)."""
        import torch

        from hgloc.geometry import matrix_to_pose

        T = self.read_pose(rec)
        try:
            q, t = matrix_to_pose(torch.from_numpy(T))
        except ValueError as err:
            raise DataError(f"{self.describe(rec, 'pose')}: {err}") from None
        return q.numpy(), t.numpy()


class FolderScene(SevenScenesSource):
    """A scene extracted to ``ROOT/<scene>/`` (``seq-XX/frame-XXXXXX.*`` files)."""

    layout = "folder"

    def _read_text(self, name: str) -> str | None:
        p = self.path / name
        return p.read_text(errors="replace") if p.is_file() else None

    def has_sequence(self, seq: int) -> bool:
        return (self.path / sequence_dirname(seq)).is_dir()

    def _sequence_files(self, seq):
        sdir = sequence_dirname(seq)
        names, stamps = [], {}
        with os.scandir(self.path / sdir) as it:
            for entry in it:
                if _FRAME_RE.match(entry.name) and entry.is_file():
                    rel = f"{sdir}/{entry.name}"
                    st = entry.stat()
                    stamps[rel] = f"{st.st_size}:{st.st_mtime_ns}"
                    names.append((entry.name, rel))
        return _group_frames(names, self.describe(name=sdir)), stamps

    def read(self, rec, kind):
        path = self.path / rec.name(kind)
        try:
            return path.read_bytes()
        except OSError as err:
            raise DataError(
                f"scene {self.name!r}: cannot read {path}: {err.strerror or err}"
            ) from None

    def describe(self, rec=None, kind="color", name=""):
        return str(self.path / (rec.name(kind) if rec is not None else name))


def _is_scene_dir(path: Path) -> bool:
    return any((path / f).is_file() for f in SPLIT_FILES.values())


def is_scene_zip(path: Path) -> bool | None:
    """Return whether an archive is a 7-Scenes scene, None when it cannot be read."""
    try:
        with zipfile.ZipFile(path) as z:
            names = [clean_member(n) for n in z.namelist()]
    except (OSError, zipfile.BadZipFile, ValueError):
        return None
    return zip_prefix(names, path.stem, SPLIT_FILES.values()) is not None


def find_scenes(root: str | os.PathLike) -> list[str]:
    """Return the sorted names of every scene under ``root``.

    A scene is a folder ``ROOT/<name>/`` or an archive ``ROOT/<name>.zip`` holding a
    ``TrainSplit.txt`` or ``TestSplit.txt``; any name is accepted, not only the seven. A
    ``root`` that is itself a scene folder gives its own name. An archive that cannot be read
    is listed so that opening it reports the problem.

    Raises:
        DataError: ``root`` is not a folder.
    """
    # An archive that cannot be read (is_scene_zip gives None) is listed, so that opening
    # it reports the problem.
    return find_scene_names(root, "7-Scenes", _is_scene_dir, lambda p: is_scene_zip(p) is not False)


def open_scene(root: str | os.PathLike, name: str) -> SevenScenesSource:
    """Return the :class:`SevenScenesSource` of scene ``name`` under ``root``.

    The extracted folder ``ROOT/<name>/`` is preferred over the archive ``ROOT/<name>.zip``.

    Raises:
        DataError: no such scene, or an archive that cannot be opened.
    """
    root = Path(root)
    if _is_scene_dir(root) and root.name == name:
        return FolderScene(root, name)
    if (root / name).is_dir() and _is_scene_dir(root / name):
        return FolderScene(root / name, name)
    if (root / f"{name}.zip").is_file():
        from hgloc.data.sevenscenes_zip import ZipScene

        return ZipScene(root / f"{name}.zip", name)
    found = find_scenes(root) if root.is_dir() else []
    raise DataError(
        f"scene {name!r} not found in {root} (expected {root / name}/ or {root / name}.zip "
        f"with TrainSplit.txt/TestSplit.txt; found: {', '.join(found) or 'no scene'})"
    )


def __getattr__(name: str):
    if name == "ZipScene":  # defined beside, to keep each module short
        from hgloc.data.sevenscenes_zip import ZipScene

        return ZipScene
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
