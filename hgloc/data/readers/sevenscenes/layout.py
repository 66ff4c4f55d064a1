"""Microsoft 7-Scenes: file formats, scene facts, frame records and the layout's scene source.

The folders and the official archives are read by
:mod:`~hgloc.data.readers.sevenscenes.folders` and
:mod:`~hgloc.data.readers.sevenscenes.zips`; images are decoded by :mod:`hgloc.data.images`.

The layout of a scene on disk is described in :mod:`hgloc.data.readers.sevenscenes`.
"""

from __future__ import annotations

import abc
import re
from dataclasses import dataclass

import numpy as np

from hgloc.core.errors import DataError
from hgloc.data.readers import base as _scene
from hgloc.data.readers.base import Listing, Problems, SceneSource
from hgloc.data.readers.fields import check_position
from hgloc.geometry import check_pose_matrix, matrix_to_pose

__all__ = [
    "FRAME_RE",
    "COLOR_FROM_DEPTH",
    "COLOR_INTRINSICS",
    "DEPTH_INTRINSICS",
    "KINECT_INTRINSICS",
    "SCENES",
    "SPLIT_FILES",
    "FrameRecord",
    "SevenScenesSource",
    "format_pose",
    "format_split",
    "frame_stem",
    "group_frames",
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

#: Kinect intrinsics commonly used with 7-Scenes (pixels, 640x480): the depth camera's
#: (the synthetic renderer's default camera).
KINECT_INTRINSICS = {"fx": 585.0, "fy": 585.0, "cx": 320.0, "cy": 240.0}
#: The depth camera's intrinsics (640x480); the raw depth maps are in this camera.
DEPTH_INTRINSICS = KINECT_INTRINSICS
#: The colour camera's intrinsics (640x480): the RGB focal of the dataset page.
COLOR_INTRINSICS = {"fx": 525.0, "fy": 525.0, "cx": 320.0, "cy": 240.0}
#: ``color_from_depth``: the Kinect depth-to-RGB calibration (metres; maps points in the depth
#: camera's frame to the colour camera's), as DSAC*'s setup scripts use it. The 7-Scenes
#: ``pose.txt`` is the depth camera's ``world_from_cam``; the colour camera's is
#: ``pose @ inv(COLOR_FROM_DEPTH)`` (what the D-SLAM files of the pGT benchmark hold).
COLOR_FROM_DEPTH = (
    (0.99996518012567637, 0.0026765126468950343, -0.0079041012313000904, -0.025558943178152542),
    (-0.0027409311281316700, 0.99996302803027592, -0.0081504520778013286, 0.00010109636268061706),
    (0.0078819942130445332, 0.0081718328771890631, 0.99993554558014031, 0.0020318321729487039),
    (0.0, 0.0, 0.0, 1.0),
)

SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt"}

_SEQUENCE_RE = re.compile(r"^\s*sequence\s*(\d+)\s*$", re.IGNORECASE)


def format_pose_value(v: float) -> str:
    """Return one pose value as the real files write it: ``%.7e``, 3-digit exponent, width 15.

    Args:
        v: one entry of the pose matrix.
    """
    mantissa, exponent = f"{v:.7e}".split("e")
    return f"{mantissa}e{exponent[0]}{int(exponent[1:]):03d}".rjust(15)


def format_pose(world_from_cam: np.ndarray) -> str:
    """Return the text of a ``frame-XXXXXX.pose.txt`` file for a 4x4 matrix.

    Each value is followed by a TAB and each row ends in CRLF, as in the real dataset.

    Args:
        world_from_cam: the ``(4, 4)`` camera-to-world matrix (the depth camera's in the real
            dataset; translation in metres).

    Raises:
        ValueError: a matrix that is not 4x4.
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

    Args:
        text: the file's text (a leading BOM is dropped; any whitespace separates values).
        name: the file, for messages.

    Raises:
        ValueError: naming ``name``, when the text does not hold exactly 16 numbers or they
            fail :func:`~hgloc.geometry.check_pose_matrix` (non-finite values, a last row
            other than ``0 0 0 1``, or a rotation block that is not a rotation).
    """
    try:
        values = [float(tok) for tok in text.lstrip("\ufeff").split()]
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
    """Return the text of a ``TrainSplit.txt``/``TestSplit.txt`` listing ``sequences``.

    Args:
        sequences: sequence numbers, written in this order as ``sequenceN`` lines (CRLF).
    """
    return "".join(f"sequence{s}\r\n" for s in sequences)


def parse_split(text: str, name: str = "split file") -> list[int]:
    """Return the sequence numbers listed in a split file's text (``sequence1`` ...).

    Args:
        text: the file's text; blank lines are skipped, a leading BOM is dropped, and
            ``sequenceN`` is read case-insensitively with optional spaces.
        name: the file, for messages.

    Raises:
        ValueError: naming ``name`` and the line, for a line that is not ``sequenceN``, or
            a file that lists no sequence.
    """
    seqs = []
    for lineno, line in enumerate(text.lstrip("\ufeff").splitlines(), 1):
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
    """Return the folder name of sequence ``seq`` (``seq-01``).

    Args:
        seq: sequence number.
    """
    return f"seq-{seq:02d}"


def frame_stem(frame: int) -> str:
    """Return the file stem of frame ``frame`` (``frame-000000``).

    Args:
        frame: frame number within its sequence.
    """
    return f"frame-{frame:06d}"


# --------------------------------------------------------------------------------------
# Reader: scenes from extracted folders or from the official zip archives, read in place.
# --------------------------------------------------------------------------------------

KINDS = _scene.KINDS
_SUFFIX = {"color": ".color.png", "depth": ".depth.png", "pose": ".pose.txt"}
FRAME_RE = re.compile(r"^frame-(\d+)\.(color\.png|depth\.png|pose\.txt)$")
_KIND_OF = {"color.png": "color", "depth.png": "depth", "pose.txt": "pose"}


@dataclass(frozen=True)
class FrameRecord(_scene.FrameRecord):
    """A 7-Scenes frame (see :class:`hgloc.data.readers.base.FrameRecord`).

    Absent files are named as the dataset would name them (``seq-01/frame-000007.pose.txt``).
    """

    def name(self, kind: str) -> str:
        """Return the file name of ``kind`` of this frame, as the dataset names it.

        Args:
            kind: ``color``, ``depth`` or ``pose``.

        Returns:
            The name relative to the scene (a member name in an archive), or, for an absent
            file, the name it would have (``seq-01/frame-000007.pose.txt``).
        """
        return (
            getattr(self, kind)
            or f"{sequence_dirname(self.seq)}/{frame_stem(self.frame)}{_SUFFIX[kind]}"
        )


def group_frames(names, where: str) -> dict[int, dict[str, str]]:
    """Return ``{frame: {kind: name}}`` from ``(basename, full name)`` pairs.

    Args:
        names: ``(basename, full name)`` pairs of a sequence's files; basenames that are not
            ``frame-XXXXXX.{color.png,depth.png,pose.txt}`` are ignored.
        where: the sequence's folder or archive, for messages.

    Raises:
        DataError: two files for the same frame and kind (``frame-7`` and ``frame-007``).
    """
    frames: dict[int, dict[str, str]] = {}
    for base, full in names:
        m = FRAME_RE.match(base)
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
    """One 7-Scenes scene, from a folder or an official archive.

    See :func:`hgloc.data.readers.sevenscenes.open_scene`.
    """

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
        """Return whether sequence ``seq`` is present.

        Args:
            seq: sequence number (``1`` for ``seq-01``).
        """

    # -- shared -------------------------------------------------------------------------
    def split_sequences(self, split: str) -> list[int]:
        """Return the sequence numbers of ``split`` (``train``/``test``) from its split file.

        Args:
            split: ``train`` or ``test``.

        Raises:
            ValueError: an unknown split.
            DataError: a missing or malformed split file, or a sequence that both split files
                list.
        """
        if split not in SPLIT_FILES:
            raise ValueError(f"split must be one of {sorted(SPLIT_FILES)}, got {split!r}")
        fname = SPLIT_FILES[split]
        text = self._read_text(fname)
        where = self.describe(name=fname)
        if text is None:
            raise DataError(f"scene {self.name!r}: missing split file {where}")
        try:
            seqs = parse_split(text, where)
        except ValueError as err:
            raise DataError(f"scene {self.name!r}: {err}") from None
        other = next(s for s in SPLIT_FILES if s != split)
        other_text = self._read_text(SPLIT_FILES[other])
        if other_text is not None:
            try:
                both = sorted(set(seqs) & set(parse_split(other_text)))
            except ValueError:
                both = []  # the other split's own listing reports its problem
            if both:
                files = [self.describe(name=SPLIT_FILES[s]) for s in SPLIT_FILES]
                raise DataError(
                    f"scene {self.name!r}: sequence(s) {', '.join(map(str, both))} listed in "
                    f"both {files[0]} and {files[1]}: a test sequence must not be trained on"
                )
        return seqs

    def sequence_frames(self, seq: int, split: str) -> list[FrameRecord]:
        """Return the frames of sequence ``seq``, ordered by frame number.

        Args:
            seq: sequence number.
            split: the split that lists it (``train`` or ``test``), recorded in each frame.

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
        """Return every frame of ``split``, ordered by sequence then frame number.

        Unlike :meth:`list_split`, any problem raises.

        Args:
            split: ``train`` or ``test``.

        Raises:
            DataError: a bad split file, or a missing or broken sequence.
        """
        return [
            r
            for seq in sorted(self.split_sequences(split))
            for r in self.sequence_frames(seq, split)
        ]

    def list_split(self, split: str, problems: Problems) -> Listing:
        """Return the frames of ``split``; a missing or broken sequence goes to ``problems``.

        Args:
            split: ``train`` or ``test``.
            problems: where missing or broken sequences are reported.

        Raises:
            DataError: a missing or malformed split file.
        """
        seqs = sorted(set(self.split_sequences(split)))
        recs: list[FrameRecord] = []
        for seq in seqs:
            try:
                recs.extend(self.sequence_frames(seq, split))
            except DataError as err:
                problems.report(err, split, seq, None, sequence_dirname(seq))
        return Listing(recs, seqs)

    def first_record(self) -> FrameRecord | None:
        """Return the first frame of the scene (train first), or None when listing fails.

        Only the first sequence of the split is listed, not the whole split.
        """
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

        Args:
            rec: a frame listed by :meth:`list_split`.

        Raises:
            DataError: naming the file, when it is missing or :func:`parse_pose` rejects it
                (not 16 numbers, or a matrix that fails
                :func:`hgloc.geometry.check_pose_matrix`).
        """
        where = self.describe(rec, "pose")
        data = self._require(rec, "pose")
        try:
            return parse_pose(data.decode("utf-8-sig", errors="replace"), where)
        except ValueError as err:
            raise DataError(f"scene {self.name!r}: {err}") from None

    def camera_pose(self, rec: FrameRecord) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(q, t)`` float64 of the pose file (projected onto a rotation, ``w >= 0``).

        ``q`` ``(4,)`` is the camera-to-world quaternion ``(w, x, y, z)``, ``t`` ``(3,)`` the
        camera centre (metres).

        Args:
            rec: a frame listed by :meth:`list_split`.

        Raises:
            DataError: naming the file: missing, malformed, or a translation beyond
                :data:`~hgloc.data.readers.fields.MAX_POSITION_M`.
        """
        import torch

        T = self.read_pose(rec)
        check_position(
            T[:3, 3], f"scene {self.name!r}: {self.describe(rec, 'pose')}", "translation"
        )
        try:
            q, t = matrix_to_pose(torch.from_numpy(T))
        except ValueError as err:
            raise DataError(f"{self.describe(rec, 'pose')}: {err}") from None
        return q.numpy(), t.numpy()
