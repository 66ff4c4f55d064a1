"""Microsoft 7-Scenes: file formats, scene facts and (below) the dataset reader.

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
import struct
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hgloc.errors import DataError

if TYPE_CHECKING:
    import torch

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

KINDS = ("color", "depth", "pose")
_SUFFIX = {"color": ".color.png", "depth": ".depth.png", "pose": ".pose.txt"}
_FRAME_RE = re.compile(r"^frame-(\d+)\.(color\.png|depth\.png|pose\.txt)$")
_KIND_OF = {"color.png": "color", "depth.png": "depth", "pose.txt": "pose"}
_SEQ_DIR_RE = re.compile(r"^seq-(\d+)$")
_SEQ_ZIP_RE = re.compile(r"^seq-(\d+)\.zip$")


@dataclass(frozen=True)
class FrameRecord:
    """One frame of a scene: where its three files are and a stamp of their identity.

    Attributes:
        scene: scene name (``chess``).
        split: ``train`` or ``test``.
        seq: sequence number (``1`` for ``seq-01``).
        frame: frame number (``0`` for ``frame-000000``).
        color, depth, pose: the file's path relative to the scene folder (folders) or its
            member name inside the sequence archive (zips); ``None`` when the file is absent.
        stamp: per file ``size:mtime_ns`` (folders) or ``size:crc32`` (zips), ``-`` when
            absent; it changes when a file changes and feeds the shard fingerprint.
    """

    scene: str
    split: str
    seq: int
    frame: int
    color: str | None
    depth: str | None
    pose: str | None
    stamp: tuple[str, str, str]

    def name(self, kind: str) -> str:
        """Return the file name of ``kind`` (``color``, ``depth`` or ``pose``) of this frame."""
        return (
            getattr(self, kind)
            or f"{sequence_dirname(self.seq)}/{frame_stem(self.frame)}{_SUFFIX[kind]}"
        )


def _clean_member(name: str) -> str:
    """Return a zip member name with ``\\`` as ``/`` and no leading ``./`` or ``/``.

    Member names are only ever matched against the expected names, never joined to a path.
    """
    name = name.replace("\\", "/")
    while name.startswith("./"):
        name = name[2:]
    return name.lstrip("/")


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


class SceneSource(abc.ABC):
    """One 7-Scenes scene, from a folder or an official archive (see :func:`open_scene`).

    Handles are opened lazily and per process: a source can be pickled (to worker processes)
    and is reopened there; no file handle crosses a process boundary.
    """

    layout = ""

    def __init__(self, path: Path, name: str):
        self.path = Path(path)
        self.name = name
        self._pid = None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r}, {self.name!r})"

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        for key in self._handle_keys():
            state[key] = None
        state["_pid"] = None
        return state

    def _handle_keys(self) -> tuple[str, ...]:
        return ()

    def __enter__(self) -> SceneSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:  # noqa: B027 - a no-op for layouts without handles
        """Close any open file handles (they are reopened on the next read)."""

    # -- implemented by each layout -----------------------------------------------------
    @abc.abstractmethod
    def _read_text(self, name: str) -> str | None:
        """Return the text of a top-level file of the scene, or None when it is absent."""

    @abc.abstractmethod
    def _sequence_files(self, seq: int) -> tuple[dict[int, dict[str, str]], dict[str, str]]:
        """Return ``({frame: {kind: name}}, {name: stamp})`` of one sequence."""

    @abc.abstractmethod
    def read(self, rec: FrameRecord, kind: str) -> bytes:
        """Return the raw bytes of ``kind`` (``color``, ``depth``, ``pose``) of frame ``rec``."""

    @abc.abstractmethod
    def describe(self, rec: FrameRecord | None = None, kind: str = "color", name: str = "") -> str:
        """Return a user-facing location of a file of this scene, for messages."""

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

    def _require(self, rec: FrameRecord, kind: str) -> bytes:
        if getattr(rec, kind) is None:
            raise DataError(f"scene {self.name!r}: missing file {self.describe(rec, kind)}")
        return self.read(rec, kind)

    def read_color(self, rec: FrameRecord) -> bytes:
        """Return the PNG bytes of the colour image of ``rec``."""
        return self._require(rec, "color")

    def read_depth(self, rec: FrameRecord) -> bytes:
        """Return the PNG bytes of the depth image of ``rec``."""
        return self._require(rec, "depth")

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


class FolderScene(SceneSource):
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


class _Slice:
    """A read-only, seekable file over ``[start, start + size)`` of a file descriptor.

    Lets :class:`zipfile.ZipFile` read a *stored* nested archive in place with random access
    (``pread``, no shared position); seeking in a ``ZipExtFile`` instead re-reads from the
    start of the member on every backward seek.
    """

    def __init__(self, fd: int, start: int, size: int):
        self._fd, self._start, self._size, self._pos = fd, start, size, 0

    def seekable(self) -> bool:
        return True

    def readable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._pos

    def seek(self, offset: int, whence: int = 0) -> int:
        base = {0: 0, 1: self._pos, 2: self._size}[whence]
        self._pos = max(0, base + offset)
        return self._pos

    def read(self, n: int = -1) -> bytes:
        left = self._size - self._pos
        n = left if n is None or n < 0 else min(n, left)
        if n <= 0:
            return b""
        data = os.pread(self._fd, n, self._start + self._pos)
        self._pos += len(data)
        return data

    def close(self) -> None:
        pass


class ZipScene(SceneSource):
    """A scene as the official archive ``ROOT/<scene>.zip``, read in place without extraction.

    The archive holds ``<scene>/TrainSplit.txt``, ``<scene>/TestSplit.txt`` and one nested
    ``<scene>/seq-XX.zip`` per sequence (an already-extracted ``<scene>/seq-XX/`` inside the
    archive is accepted too). Nested archives stored without compression (as the official
    ones) are read with random access; compressed ones through a seekable stream, slower.
    """

    layout = "zip"

    def __init__(self, path: Path, name: str):
        super().__init__(path, name)
        self._zip = self._fd = None
        self._inner: dict[int, zipfile.ZipFile] = {}
        outer = self._outer()
        infos = {_clean_member(i.filename): i for i in outer.infolist()}
        self.prefix = _zip_prefix(infos, name)
        if self.prefix is None:
            raise DataError(f"{self.path}: no TrainSplit.txt or TestSplit.txt in the archive")
        # seq -> member of its nested archive (or None when extracted inside the outer zip)
        self.sequences: dict[int, str | None] = {}
        flat: dict[int, list] = {}
        for clean, info in infos.items():
            if not clean.startswith(self.prefix):
                continue
            parts = clean[len(self.prefix) :].split("/")
            if len(parts) == 1 and (m := _SEQ_ZIP_RE.match(parts[0])):
                self.sequences[int(m.group(1))] = info.filename
            elif (
                len(parts) == 2 and (m := _SEQ_DIR_RE.match(parts[0])) and _FRAME_RE.match(parts[1])
            ):
                flat.setdefault(int(m.group(1)), []).append((parts[1], info))
        self._flat = {s: v for s, v in flat.items() if s not in self.sequences}
        for s in self._flat:
            self.sequences[s] = None

    def _handle_keys(self):
        return ("_zip", "_fd", "_inner")

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._inner = {}

    def _check_pid(self) -> None:
        if self._pid != os.getpid():  # a fork inherited handles: never share them
            self._zip, self._fd, self._inner, self._pid = None, None, {}, os.getpid()

    def _outer(self) -> zipfile.ZipFile:
        self._check_pid()
        if self._zip is None:
            try:
                self._zip = zipfile.ZipFile(self.path)
                self._fd = os.open(self.path, os.O_RDONLY)
            except (OSError, zipfile.BadZipFile, ValueError) as err:
                raise DataError(
                    f"scene {self.name!r}: cannot open archive {self.path}: {err}"
                ) from None
        return self._zip

    def close(self):
        for z in self._inner.values():
            z.close()
        if self._zip is not None and self._pid == os.getpid():
            self._zip.close()
            os.close(self._fd)
        self._zip, self._fd, self._inner = None, None, {}

    def _read_text(self, name):
        try:
            return self._outer().read(self.prefix + name).decode(errors="replace")
        except KeyError:
            return None
        except (OSError, zipfile.BadZipFile, ValueError) as err:
            raise DataError(
                f"scene {self.name!r}: cannot read {self.describe(name=name)}: {err}"
            ) from None

    def has_sequence(self, seq):
        return seq in self.sequences

    def _inner_zip(self, seq: int) -> zipfile.ZipFile:
        outer = self._outer()
        if seq not in self._inner:
            member = self.sequences[seq]
            where = f"{self.path}:{member}"
            try:
                info = outer.getinfo(member)
                if info.compress_type == zipfile.ZIP_STORED and not info.flag_bits & 1:
                    head = os.pread(self._fd, 30, info.header_offset)
                    if len(head) != 30 or head[:4] != b"PK\x03\x04":
                        raise zipfile.BadZipFile("bad local header")
                    name_len, extra_len = struct.unpack("<HH", head[26:30])
                    start = info.header_offset + 30 + name_len + extra_len
                    fileobj = _Slice(self._fd, start, info.compress_size)
                else:
                    fileobj = outer.open(member)
                self._inner[seq] = zipfile.ZipFile(fileobj)
            except (OSError, zipfile.BadZipFile, ValueError, RuntimeError) as err:
                raise DataError(
                    f"scene {self.name!r}: broken sequence archive {where}: {err}"
                ) from None
        return self._inner[seq]

    def _sequence_files(self, seq):
        if self.sequences[seq] is None:
            infos = self._flat[seq]
            names = [(base, info.filename) for base, info in infos]
            stamps = {info.filename: f"{info.file_size}:{info.CRC:08x}" for _, info in infos}
        else:
            sdir = sequence_dirname(seq)
            allowed = {"", sdir, self.prefix + sdir}
            names, stamps = [], {}
            for info in self._inner_zip(seq).infolist():
                clean = _clean_member(info.filename)
                head, _, base = clean.rpartition("/")
                if head in allowed and _FRAME_RE.match(base):
                    names.append((base, info.filename))
                    stamps[info.filename] = f"{info.file_size}:{info.CRC:08x}"
        return _group_frames(names, self.describe(name=sequence_dirname(seq))), stamps

    def read(self, rec, kind):
        member = getattr(rec, kind)
        try:
            z = self._outer() if self.sequences.get(rec.seq) is None else self._inner_zip(rec.seq)
            return z.read(member)
        except DataError:
            raise
        except (OSError, KeyError, zipfile.BadZipFile, ValueError, RuntimeError, EOFError) as err:
            raise DataError(
                f"scene {self.name!r}: cannot read {self.describe(rec, kind)}: {err}"
            ) from None

    def describe(self, rec=None, kind="color", name=""):
        if rec is None:
            return f"{self.path}:{self.prefix}{name}"
        member = self.sequences.get(rec.seq)
        inner = f"{member}:" if member else ""
        return f"{self.path}:{inner}{rec.name(kind)}"


def _zip_prefix(infos: dict, name: str) -> str | None:
    """Return the folder inside an archive that holds the split files (``chess/``), or None."""
    dirs = set()
    for clean in infos:
        head, _, base = clean.rpartition("/")
        if base in SPLIT_FILES.values() and "/" not in head:
            dirs.add(head)
    for cand in (name, ""):
        if cand in dirs:
            return f"{cand}/" if cand else ""
    return f"{sorted(dirs)[0]}/" if len(dirs) == 1 else None


def _is_scene_dir(path: Path) -> bool:
    return any((path / f).is_file() for f in SPLIT_FILES.values())


def _is_scene_zip(path: Path) -> bool:
    """Return whether an archive is a 7-Scenes scene; unreadable ones count (to be reported)."""
    try:
        with zipfile.ZipFile(path) as z:
            return (
                _zip_prefix({_clean_member(n): None for n in z.namelist()}, path.stem) is not None
            )
    except (OSError, zipfile.BadZipFile, ValueError):
        return True


def find_scenes(root: str | os.PathLike) -> list[str]:
    """Return the sorted names of every scene under ``root``.

    A scene is a folder ``ROOT/<name>/`` or an archive ``ROOT/<name>.zip`` holding a
    ``TrainSplit.txt`` or ``TestSplit.txt``; any name is accepted, not only the seven. A
    ``root`` that is itself a scene folder gives its own name. An archive that cannot be read
    is listed so that opening it reports the problem.

    Raises:
        DataError: ``root`` is not a folder.
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"7-Scenes root {root} is not a folder")
    if _is_scene_dir(root):
        return [root.name]
    names = set()
    for entry in sorted(root.iterdir()):
        if entry.is_dir() and _is_scene_dir(entry):
            names.add(entry.name)
        elif entry.is_file() and entry.suffix.lower() == ".zip" and _is_scene_zip(entry):
            names.add(entry.stem)
    return sorted(names)


def open_scene(root: str | os.PathLike, name: str) -> SceneSource:
    """Return the :class:`SceneSource` of scene ``name`` under ``root``.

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
        return ZipScene(root / f"{name}.zip", name)
    found = find_scenes(root) if root.is_dir() else []
    raise DataError(
        f"scene {name!r} not found in {root} (expected {root / name}/ or {root / name}.zip "
        f"with TrainSplit.txt/TestSplit.txt; found: {', '.join(found) or 'no scene'})"
    )


def _bytes_tensor(data: bytes, name: str):
    import torch

    if not data:
        raise DataError(f"{name}: empty file")
    return torch.frombuffer(bytearray(data), dtype=torch.uint8)


def decode_color(data: bytes, name: str = "image") -> torch.Tensor:
    """Return the RGB image ``(3, H, W)`` uint8 of encoded PNG/JPEG bytes.

    Raises:
        DataError: naming ``name``, when the bytes are not a decodable image.
    """
    import torch  # imported here: the format primitives above need neither torch nor torchvision
    from torchvision.io import ImageReadMode, decode_image

    try:
        img = decode_image(_bytes_tensor(data, name), mode=ImageReadMode.RGB)
    except RuntimeError as err:
        raise DataError(f"{name}: cannot decode image ({str(err).splitlines()[0]})") from None
    if img.dtype != torch.uint8:  # 16-bit colour PNG
        img = (img.to(torch.int32) // 257).to(torch.uint8)
    return img


def decode_depth(data: bytes, name: str = "depth") -> np.ndarray:
    """Return the depth map ``(H, W)`` uint16 (millimetres; 0 and 65535 invalid) of PNG bytes.

    Raises:
        DataError: naming ``name``, when the bytes are not a single-channel 16-bit PNG.
    """
    import torch
    from torchvision.io import ImageReadMode, decode_png

    try:
        img = decode_png(_bytes_tensor(data, name), mode=ImageReadMode.UNCHANGED)
    except RuntimeError as err:
        raise DataError(f"{name}: cannot decode depth PNG ({str(err).splitlines()[0]})") from None
    if img.shape[0] != 1 or img.dtype != torch.uint16:
        raise DataError(
            f"{name}: depth must be a 1-channel 16-bit PNG, got {img.shape[0]} channel(s) of {img.dtype}"
        )
    return img[0].numpy()
