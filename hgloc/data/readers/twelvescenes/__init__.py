"""12-Scenes (Valentin et al., 3DV 2016), from the official archives read in place or folders.

Layout of the four official archives (``apt1.zip``, ``apt2.zip``, ``office1.zip``,
``office2.zip``), one room a scene::

    ROOT/<apt>.zip                      holding <apt>/<room>/..., or extracted:
    ROOT/<apt>/<room>/info.txt          "key = value" lines: image sizes, 4x4 intrinsics
    ROOT/<apt>/<room>/split.txt         "sequence0 [frames=357]  [start=0 ; end=356]"
    ROOT/<apt>/<room>/data/frame-000000.color.jpg   1296x968 RGB
    ROOT/<apt>/<room>/data/frame-000000.depth.png   640x480 uint16 millimetres, 0 = none
    ROOT/<apt>/<room>/data/frame-000000.pose.txt    4x4 world_from_cam (as 7-Scenes)

A scene is named ``<apt>-<room>`` (``apt1-kitchen``). The split is DSAC++/DSAC*'s: the first
``frames=N`` frames in frame-number order (the name order of the six-digit names) are the
test split (sequence 0, as ``split.txt`` names it), every other frame trains (sequence 1).
Some pose files hold ``INF`` values (a line containing ``INF``, the test of DSAC*'s
``setup_12scenes.py``: the files came from an MSVC build, which wrote ``-1.#INF00``, a
token ``float()`` rejects): those frames have no pose; they are left out of both
splits and listed under the manifest's ``skipped``, whatever ``--on-error`` says (they are
part of the dataset, not damage). The intrinsics of ``info.txt``
(:func:`~hgloc.data.readers.twelvescenes.layout.parse_info`) are stored in the manifest's
``source.intrinsics``. Every name, number and size is checked (``docs/security.md``):
members are matched only against ``data/frame-XXXXXX.*`` names, folders are read only
inside the room (symlinks resolved). The formats and facts are in
:mod:`~hgloc.data.readers.twelvescenes.layout`.
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

from hgloc.core.errors import DataError
from hgloc.data.readers import base as _scene
from hgloc.data.readers.access import (
    FolderTree,
    Tree,
    ZipTree,
    check_inside,
    check_scene_name,
    clean_member,
)
from hgloc.data.readers.base import Listing, Problems, SceneSource
from hgloc.data.readers.fields import check_position
from hgloc.data.readers.registry import FormatDescriptor, register_format
from hgloc.data.readers.sevenscenes.layout import parse_pose
from hgloc.data.readers.twelvescenes.layout import (
    DATA_DIR,
    FRAME_RE,
    INFO_FILE,
    KIND_OF,
    MAX_FRAME,
    SPLIT_FILE,
    frame_name,
    parse_info,
    parse_split,
    scene_parts,
)
from hgloc.geometry import matrix_to_pose

__all__ = ["FrameRecord", "TwelveScenesScene", "find_scenes", "open_scene"]


# -- the scene ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class FrameRecord(_scene.FrameRecord):
    """A 12-Scenes frame; absent files are named as the dataset would name them."""

    def name(self, kind: str) -> str:
        """Return the file name of ``kind`` of this frame, as the dataset names it.

        Args:
            kind: ``color``, ``depth`` or ``pose``.

        Returns:
            The name relative to the room (``data/frame-000178.color.jpg``), or, for an
            absent file, the name it would have.
        """
        return getattr(self, kind) or frame_name(self.frame, kind)


def _has_inf(data: bytes) -> bool:
    """Whether a pose file marks an invalid pose: any line containing ``INF``, in any case.

    As DSAC*'s ``setup_12scenes.py`` tests it; this covers MSVC's ``-1.#INF00``, ``inf`` and
    ``Infinity`` alike.
    """
    text = data.decode("utf-8-sig", errors="replace").upper()
    return any("INF" in line for line in text.splitlines())


class TwelveScenesScene(SceneSource):
    """One 12-Scenes room, from its folder or its apartment's archive (see :func:`open_scene`).

    Attributes:
        intrinsics: :func:`parse_info` of the room's ``info.txt``.
        test_frames: how many frames, first in order, ``split.txt`` makes the test split.
    """

    dataset = "12scenes"

    def __init__(self, path: Path, name: str, tree: Tree):
        """Read the room's ``info.txt`` and ``split.txt``; the frames are listed later.

        Args:
            path: the room's folder, or its apartment's archive.
            name: scene name, ``<apt>-<room>``.
            tree: a ``FolderTree`` or ``ZipTree`` over the room's files (``info.txt``,
                ``split.txt``, ``data/``).

        Raises:
            DataError: a missing or bad ``info.txt`` or ``split.txt``.
        """
        super().__init__(path, name)
        self.tree, self.layout = tree, tree.layout
        self._listing: dict[str, tuple] = {}
        texts = {}
        for fname in (INFO_FILE, SPLIT_FILE):
            texts[fname] = tree.read_text(fname)
            if texts[fname] is None:
                raise DataError(f"scene {name!r}: missing {tree.describe(fname)}")
        self.intrinsics = parse_info(texts[INFO_FILE], tree.describe(INFO_FILE))
        self.test_seq, self.test_frames = parse_split(texts[SPLIT_FILE], tree.describe(SPLIT_FILE))

    def _handle_keys(self):
        return ("_listing",)

    def close(self):
        """Close the tree's handles (they reopen on the next read)."""
        self.tree.close()

    def _data_names(self) -> list[str]:
        if isinstance(self.tree, ZipTree):
            return [n for n in self.tree.index() if n.startswith(f"{DATA_DIR}/")]
        folder = self.tree.path / DATA_DIR
        if not folder.is_dir():
            return []
        check_inside(self.tree.path, folder, f"scene {self.name!r}: ")
        with os.scandir(folder) as it:
            return [f"{DATA_DIR}/{e.name}" for e in it if e.is_file()]

    def _frame_files(self) -> dict[int, dict[str, str]]:
        """Return ``{frame: {kind: name}}`` of ``data/frame-XXXXXX.*``, ordered by frame."""
        frames: dict[int, dict[str, str]] = {}
        for rel in self._data_names():
            m = FRAME_RE.match(rel[len(DATA_DIR) + 1 :])
            if m is None:
                continue
            number, kind = int(m.group(1)), KIND_OF[m.group(2)]
            if number > MAX_FRAME:
                raise DataError(f"{self.describe(name=rel)}: frame number {number} is too large")
            entry = frames.setdefault(number, {})
            if kind in entry:
                raise DataError(
                    f"scene {self.name!r}: two files for frame {number} {kind}: "
                    f"{entry[kind]!r}, {rel!r}"
                )
            entry[kind] = rel
        if len(frames) <= self.test_frames:
            raise DataError(
                f"scene {self.name!r}: {self.describe(name=SPLIT_FILE)} makes the first "
                f"{self.test_frames} frames the test split, but {self.describe(name=DATA_DIR)} "
                f"holds {len(frames)}: nothing is left to train on"
            )
        return dict(sorted(frames.items()))

    def _records(self, split: str) -> tuple[list[FrameRecord], list[dict]]:
        """Return the frames of ``split`` with a pose and the skipped entries of those without."""
        if split not in _scene.SPLITS:
            raise ValueError(f"split must be one of {_scene.SPLITS}, got {split!r}")
        if self._listing is None:  # unpickled in a worker
            self._listing = {}
        if split not in self._listing:
            frames = list(self._frame_files().items())
            test = split == "test"
            chosen = frames[: self.test_frames] if test else frames[self.test_frames :]
            seq = self.test_seq if test else self.test_seq + 1
            recs, no_pose = [], []
            for number, files in chosen:
                names = tuple(files.get(k) for k in _scene.KINDS)
                stamp = tuple((self.tree.stamp(n) or "-") if n else "-" for n in names)
                rec = FrameRecord(self.name, split, seq, number, *names, stamp)
                if rec.pose is not None and self._no_pose(rec):
                    no_pose.append(
                        {
                            "split": split,
                            "seq": seq,
                            "frame": number,
                            "file": rec.pose,
                            "reason": f"scene {self.name!r}: {self.describe(rec, 'pose')} "
                            "holds INF values: the frame has no pose",
                        }
                    )
                else:
                    recs.append(rec)
            self._listing[split] = (recs, no_pose)
        recs, no_pose = self._listing[split]
        return list(recs), [dict(e) for e in no_pose]

    def _no_pose(self, rec: FrameRecord) -> bool:
        try:
            return _has_inf(self.tree.read(rec.pose))
        except DataError:
            return False  # unreadable: decoding the frame reports it (as --on-error says)

    def list_split(self, split: str, problems: Problems) -> Listing:
        """Return the frames of ``split``, in frame order, all of one sequence number.

        The test split is ``split.txt``'s first sequence (0 in the real files), the train
        split the number after it.

        Frames whose pose file holds INF go to ``problems.entries`` (the manifest's
        ``skipped``) whatever ``--on-error``; a name that leaves the room goes to ``problems``.

        Args:
            split: ``train`` or ``test``.
            problems: where frames without a pose and refused names are reported.

        Raises:
            ValueError: an unknown split.
            DataError: a frame number too large, two files for one frame and kind, or no
                more frames than ``split.txt``'s test split takes (nothing to train on).
        """
        recs, no_pose = self._records(split)
        problems.entries.extend(no_pose)
        kept = []
        for rec in recs:
            try:
                for rel in (rec.color, rec.pose):
                    if rel is not None:
                        self.tree.check(rel)  # no symlink out of the room's folder
            except DataError as err:
                problems.report(
                    DataError(f"scene {self.name!r}: {err}"), split, rec.seq, rec.frame, rel
                )
                continue
            kept.append(rec)
        seqs = [self.test_seq if split == "test" else self.test_seq + 1]
        return Listing(kept, seqs)

    def read(self, rec, kind):
        """Return the bytes of file ``kind`` of ``rec``.

        Args:
            rec: a frame listed by :meth:`list_split`.
            kind: ``color``, ``depth`` or ``pose``.

        Raises:
            DataError: naming the file, when it is absent, unreadable or may not be read.
        """
        return self.tree.read(rec.name(kind))

    def describe(self, rec=None, kind="color", name=""):
        """Return the location of file ``kind`` of ``rec`` (or of ``name``) in the room.

        Args:
            rec: the frame whose file is meant, or None to name ``name`` instead.
            kind: which file of ``rec``: ``color``, ``depth`` or ``pose``.
            name: a name relative to the room, used when ``rec`` is None.
        """
        return self.tree.describe(rec.name(kind) if rec is not None else name)

    def camera_pose(self, rec):
        """Return ``(q, t)`` float64 of the pose file (projected onto a rotation, ``w >= 0``).

        ``q`` ``(4,)`` is the camera-to-world quaternion ``(w, x, y, z)``, ``t`` ``(3,)`` the
        camera centre (metres).

        Args:
            rec: a frame listed by :meth:`list_split`.

        Raises:
            DataError: naming the file: missing, holding INF values, malformed, or a
                translation beyond :data:`~hgloc.data.readers.fields.MAX_POSITION_M`.
        """
        import torch

        where = self.describe(rec, "pose")
        data = self._require(rec, "pose")
        if _has_inf(data):
            raise DataError(f"scene {self.name!r}: {where} holds INF values: no pose")
        try:
            T = parse_pose(data.decode("utf-8-sig", errors="replace"), where)
        except ValueError as err:
            raise DataError(f"scene {self.name!r}: {err}") from None
        check_position(T[:3, 3], f"scene {self.name!r}: {where}", "translation")
        try:
            q, t = matrix_to_pose(torch.from_numpy(T))
        except ValueError as err:
            raise DataError(f"{where}: {err}") from None
        return q.numpy(), t.numpy()


# -- finding and opening rooms ----------------------------------------------------------------


def _is_room(path: Path) -> bool:
    return (path / SPLIT_FILE).is_file()


def _zip_rooms(path: Path) -> dict[str, str] | None:
    """Return ``{room: prefix}`` of an apartment archive (``{"kitchen": "apt1/kitchen/"}``).

    None when it cannot be read. The rooms sit under ``<apt>/`` (the archive's name, or its
    only top folder) or at the top.
    """
    try:
        with zipfile.ZipFile(path) as z:
            names = [clean_member(n) for n in z.namelist()]
    except (OSError, zipfile.BadZipFile, ValueError):
        return None
    tops: dict[str, dict[str, str]] = {}
    for clean in names:
        parts = clean.split("/")
        if parts[-1] == SPLIT_FILE and len(parts) in (2, 3) and all(parts[:-1]):
            top = parts[0] if len(parts) == 3 else ""
            if parts[-2] not in (".", ".."):
                tops.setdefault(top, {})[parts[-2]] = "/".join(parts[:-1]) + "/"
    for cand in (path.stem, ""):
        if cand in tops:
            return tops[cand]
    return next(iter(tops.values())) if len(tops) == 1 else {}


def _rooms(root: Path) -> dict[str, tuple[Path, str | None]]:
    """Return ``{scene: (folder or archive, archive prefix or None)}`` of the rooms in ``root``."""
    found: dict[str, tuple[Path, str | None]] = {}
    if _is_room(root):
        return {f"{root.resolve().parent.name}-{root.resolve().name}": (root, None)}

    def rooms_of(apt_dir: Path) -> None:
        with os.scandir(apt_dir) as it:  # d_type: no stat per file of a big folder
            rooms = sorted(e.name for e in it if e.is_dir())
        for room in rooms:
            if _is_room(apt_dir / room):
                found.setdefault(f"{apt_dir.resolve().name}-{room}", (apt_dir / room, None))

    rooms_of(root)  # root is an apartment folder
    if found:
        return found
    for entry in sorted(root.iterdir()):
        if entry.is_dir():
            rooms_of(entry)
        elif entry.is_file() and entry.suffix.lower() == ".zip":
            for room, prefix in (_zip_rooms(entry) or {}).items():
                found.setdefault(f"{entry.stem}-{room}", (entry, prefix))
    return found


def find_scenes(root: str | os.PathLike) -> list[str]:
    """Return the sorted names ``<apt>-<room>`` of the 12-Scenes rooms under ``root``.

    A room is a folder holding ``split.txt``; ``root`` may hold apartment folders
    ``<apt>/<room>/`` or archives ``<apt>.zip``, be one apartment folder, or one room (then
    named after its folder and its parent). Names are checked (:func:`check_scene_name`).

    Args:
        root: the dataset folder, an apartment folder, or one room's folder.

    Raises:
        DataError: ``root`` is not a folder, or a room's name is not one folder name.
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"12-Scenes root {root} is not a folder")
    return sorted(
        check_scene_name(n, f"12-Scenes room in {root}: scene name") for n in _rooms(root)
    )


def open_scene(root: str | os.PathLike, name: str) -> TwelveScenesScene:
    """Return room ``name`` (``apt1-kitchen``) under ``root``: a folder, else ``<apt>.zip``.

    Args:
        root: what :func:`find_scenes` takes: the dataset folder, an apartment folder or a
            room's folder.
        name: the room's scene name, ``<apt>-<room>``.

    Raises:
        DataError: no such room, an archive that cannot be opened, or a missing or bad
            ``info.txt``/``split.txt``.
    """
    root = Path(root)
    check_scene_name(name)
    label = f"scene {name!r}: "
    where = _rooms(root) if root.is_dir() else {}
    if name not in where:
        found = ", ".join(sorted(where)) or "no room"
        raise DataError(
            f"scene {name!r} not found in {root} (expected <apt>/<room>/ folders or <apt>.zip "
            f"archives holding <apt>/<room>/split.txt; found: {found})"
        )
    path, prefix = where[name]
    if prefix is None:
        return TwelveScenesScene(path, name, FolderTree(path, label))
    return TwelveScenesScene(path, name, ZipTree(path, prefix, label))


def _frame_name(seq: int, frame: int) -> str:
    """The benchmark's name: ``data/frame-XXXXXX.color.jpg`` (frames numbered over the room)."""
    return frame_name(int(frame))


def _scene_folders(scene: str) -> tuple[str, ...]:
    """``hgloc synth``'s folders of a room ``<apt>-<room>``: ``(apt, room)``."""
    parts = scene_parts(scene)
    if parts is None:
        raise ValueError(
            f"the 12scenes layout names a room <apt>-<room> (apt1-kitchen), got scene {scene!r}"
        )
    return parts


register_format(
    FormatDescriptor(
        name="12scenes",
        title="12-Scenes",
        what="12-Scenes rooms (<apt>/<room>/split.txt, <apt>.zip)",
        detect=find_scenes,
        find_scenes=find_scenes,
        open_scene=open_scene,
        unit="room",
        missing="archives <apt>.zip or folders <apt>/<room>/ holding split.txt and info.txt "
        "(rooms are named <apt>-<room>)",
        order=4,
        options=frozenset({"depth"}),
        has_depth=True,
        intrinsics=True,
        depth_camera="12scenes",
        truth=("original",),
        frame_name=_frame_name,
        synth_zip="zip",
        scene_folders=_scene_folders,
    )
)
