"""Writing a scene's frames in a dataset's layout: the one writer of ``hgloc synth`` and the tests.

A layout turns :class:`Frame` objects (pose, encoded images) into *groups* of files,
``(group, [(relative name, bytes), ...])``, produced lazily so that a renderer can stream
frames through it; :func:`write_tree` then writes the groups as a folder, a flat archive
(``<scene>.zip`` holding ``<scene>/...``) or the 7-Scenes official archive (one nested
``<scene>/<group>.zip`` per sequence), each atomically (written under a temporary name,
then renamed). Same input, same bytes: archive members carry a fixed timestamp.

Every tree it writes is marked as synthetic: a folder holds :data:`MARKER` (the list of the
files written), an archive carries :data:`ZIP_COMMENT` as its comment. Replacing an existing
tree (``hgloc synth --overwrite``) is refused unless it holds that marker and nothing but
what was written (:func:`replace_problem`), so a real scene is never deleted.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hgloc.core.errors import HglocError
from hgloc.data.readers import cambridge
from hgloc.data.readers.colmap import write_model
from hgloc.data.readers.formats import get_format
from hgloc.data.readers.posefile import write_poses
from hgloc.data.readers.registry import registered
from hgloc.data.readers.sevenscenes.layout import (
    SPLIT_FILES,
    format_pose,
    format_split,
    frame_stem,
    sequence_dirname,
)
from hgloc.data.readers.synthmark import SYNTH_MARKER, SYNTH_ZIP_COMMENT
from hgloc.data.readers.twelvescenes import layout as tw
from hgloc.geometry import matrix_to_pose

__all__ = [
    "CONTAINERS",
    "IMAGES_DIR",
    "LAYOUTS",
    "MARKER",
    "MODEL_DIR",
    "POSES_FILE",
    "TEST_LIST",
    "Frame",
    "group_files",
    "image_name",
    "layout_groups",
    "replace_problem",
    "write_tree",
    "ZIP_COMMENT",
]

#: In the ``colmap`` and ``poses`` layouts: the test images, one name a line (for
#: ``prepare --test-list``), the image folder, the pose list and the model folder.
TEST_LIST = "test_images.txt"
IMAGES_DIR = "images"
POSES_FILE = "poses.txt"
MODEL_DIR = "sparse/0"
#: How groups of files are stored: a folder, one flat archive, or 7-Scenes' nested archives.
CONTAINERS = ("folder", "zip", "nested-zip")
#: The file in every folder :func:`write_tree` writes: a synthetic scene, and what it holds
#: (defined in the data layer, which detects synthetic scenes:
#: :func:`hgloc.data.readers.synthmark.is_synthetic`).
MARKER = SYNTH_MARKER
#: The comment of every archive :func:`write_tree` writes.
ZIP_COMMENT = SYNTH_ZIP_COMMENT

# A fixed timestamp keeps archives byte-identical between runs.
_ZIP_DATE = (2017, 10, 22, 0, 0, 0)
# A 12-Scenes frame without a pose: its pose file holds INF values.
_INF_POSE = "INF\tINF\tINF\tINF\r\n" * 4

Entries = Iterable[tuple[str, bytes]]
Group = tuple[str, Entries]


@dataclass(frozen=True)
class Frame:
    """One frame to write: its numbers, camera-to-world pose and encoded images.

    Attributes:
        seq, frame: sequence and frame number.
        world_from_cam: ``(4, 4)`` camera-to-world matrix (OpenCV camera axes, metres).
        color: the encoded colour image (PNG).
        depth: the encoded 16-bit depth PNG (7-Scenes only), or None.
    """

    seq: int
    frame: int
    world_from_cam: np.ndarray
    color: bytes
    depth: bytes | None = None


def _sevenscenes(splits: Mapping[str, Sequence[int]], frames: Callable[[int], Iterable[Frame]]):
    top = [
        (SPLIT_FILES[split], format_split(list(seqs)).encode("ascii"))
        for split, seqs in splits.items()
    ]

    def sequence(seq: int) -> Iterator[tuple[str, bytes]]:
        sdir = sequence_dirname(seq)
        for f in frames(seq):
            stem = f"{sdir}/{frame_stem(f.frame)}"
            yield f"{stem}.color.png", f.color
            if f.depth is not None:
                yield f"{stem}.depth.png", f.depth
            yield f"{stem}.pose.txt", format_pose(f.world_from_cam).encode("ascii")

    seqs = sorted(s for seqs in splits.values() for s in seqs)
    return [("", top)] + [(sequence_dirname(s), sequence(s)) for s in seqs]


def image_name(seq: int, frame: int) -> str:
    """Return the image name of a frame in the non-7-Scenes layouts (Cambridge's naming).

    Args:
        seq: the sequence number (``seq<N>``, unpadded).
        frame: the frame number (``frame<NNNNN>.png``, five digits).
    """
    return f"seq{seq}/frame{frame:05d}.png"


def _camera_to_world(T: np.ndarray) -> tuple[list[float], list[float]]:
    """Return ``(q, t)`` lists of a 4x4 camera-to-world matrix (projected, ``w >= 0``)."""
    import torch

    q, t = matrix_to_pose(torch.as_tensor(np.asarray(T, dtype=np.float64)))
    return q.tolist(), t.tolist()


class _Table:
    """The frames' poses, gathered while the images stream past: ``[(split, name, q, t)]``."""

    def __init__(self, splits: Mapping[str, Sequence[int]], frames, prefix: str = ""):
        self.split_of = {s: split for split, seqs in splits.items() for s in seqs}
        self.seqs = sorted(self.split_of)
        self.frames, self.prefix, self.rows = frames, prefix, []

    def images(self, seq: int) -> Iterator[tuple[str, bytes]]:
        for f in self.frames(seq):
            name = image_name(seq, f.frame)
            self.rows.append((self.split_of[seq], name, *_camera_to_world(f.world_from_cam)))
            yield self.prefix + name, f.color

    def groups(self) -> list[Group]:
        return [(f"seq{s}", self.images(s)) for s in self.seqs]

    def test_list(self) -> tuple[str, bytes]:
        names = [name for split, name, _, _ in self.rows if split == "test"]
        return TEST_LIST, "".join(f"{n}\n" for n in names).encode()


def _cambridge(splits, frames) -> list[Group]:
    table = _Table(splits, frames)

    def top() -> Iterator[tuple[str, bytes]]:
        for split, fname in cambridge.SPLIT_FILES.items():
            rows = [(n, *cambridge.from_pose(q, t)) for s, n, q, t in table.rows if s == split]
            yield fname, cambridge.format_dataset(rows, decimals=10).encode("ascii")

    return table.groups() + [("", top())]


def _poses(splits, frames) -> list[Group]:
    table = _Table(splits, frames, prefix=f"{IMAGES_DIR}/")

    def top() -> Iterator[tuple[str, bytes]]:

        buf = io.StringIO()
        write_poses(buf, ({"image": n, "q": q, "t": t} for _, n, q, t in table.rows))
        yield POSES_FILE, buf.getvalue().encode("utf-8")
        yield table.test_list()

    return table.groups() + [("", top())]


def _colmap(splits, frames, K, image_size) -> list[Group]:
    table = _Table(splits, frames, prefix=f"{IMAGES_DIR}/")

    def top() -> Iterator[tuple[str, bytes]]:

        _, names, q, t = zip(*table.rows) if table.rows else ((), (), (), ())
        with tempfile.TemporaryDirectory() as tmp:
            write_model(tmp, names, np.array(q), np.array(t), K, image_size)
            for path in sorted(Path(tmp).iterdir()):
                yield f"{MODEL_DIR}/{path.name}", path.read_bytes()
        yield table.test_list()

    return table.groups() + [("", top())]


def _jpeg(png: bytes) -> bytes:
    import torch
    from torchvision.io import decode_png, encode_jpeg

    image = decode_png(torch.frombuffer(bytearray(png), dtype=torch.uint8))
    return encode_jpeg(image, quality=90).numpy().tobytes()


def _twelvescenes(splits, frames, K, image_size) -> list[Group]:
    test = sorted(splits["test"])
    seqs = test + sorted(s for split, ss in splits.items() if split != "test" for s in ss)
    count = {"frames": 0, "test": 0}

    def data() -> Iterator[tuple[str, bytes]]:
        for seq in seqs:
            for f in frames(seq):
                n, count["frames"] = count["frames"], count["frames"] + 1
                count["test"] += seq in test
                yield tw.frame_name(n), _jpeg(f.color)
                if f.depth is not None:
                    yield tw.frame_name(n, "depth"), f.depth
                inf = seq not in test and n == count["test"]  # the first training frame
                pose = _INF_POSE if inf else format_pose(f.world_from_cam)
                yield tw.frame_name(n, "pose"), pose.encode("ascii")

    def top() -> Iterator[tuple[str, bytes]]:
        yield tw.INFO_FILE, tw.format_info(K, image_size).encode("ascii")
        yield tw.SPLIT_FILE, tw.format_split(count["test"], count["frames"]).encode("ascii")

    return [(tw.DATA_DIR, data()), ("", top())]


def layout_groups(
    layout: str,
    splits: Mapping[str, Sequence[int]],
    frames: Callable[[int], Iterable[Frame]],
    *,
    prefix: str = "",
    **camera,
) -> list[Group]:
    """Return the groups of files of a scene in ``layout`` (see the module docstring).

    Args:
        layout: one of :data:`LAYOUTS`.
        splits: ``{"train": [seq, ...], "test": [seq, ...]}``.
        frames: the frames of one sequence, in order (called once per sequence, lazily).
        prefix: a folder every name is put under (``kitchen/``: a 12-Scenes room inside
            its apartment's archive).
        camera: ``K`` (3, 3) and ``image_size`` (H, W), for layouts that store the camera
            (``colmap``, ``12scenes``).

    The layouts (``seq`` numbers as given; names ``seqN/frameXXXXX.png`` outside 7-Scenes):

    - ``7scenes``: ``TrainSplit.txt``, ``TestSplit.txt``, ``seq-XX/frame-XXXXXX.{color.png,
      depth.png,pose.txt}`` (depth only for frames that carry it);
    - ``cambridge``: ``seqN/frameXXXXX.png``, ``dataset_train.txt``, ``dataset_test.txt``
      (centre and world-to-camera quaternion, 10 decimals);
    - ``colmap``: ``images/seqN/frameXXXXX.png``, a binary model ``sparse/0/`` (one PINHOLE
      camera with ``K``; written by pycolmap) and ``test_images.txt``;
    - ``poses``: ``images/...``, ``poses.txt`` (camera-to-world, :mod:`hgloc.data.readers.posefile`) and
      ``test_images.txt``;
    - ``12scenes``: one room: ``data/frame-XXXXXX.{color.jpg,depth.png,pose.txt}`` numbered
      from 0 over the test sequences, then the training ones (colour re-encoded as JPEG;
      the first training frame's pose is ``INF``, as some real ones are), ``info.txt`` (``K``,
      ``image_size``) and ``split.txt`` (the test frames first).

    Groups are consumed in order: files listing every frame come after the frames.
    """
    groups = _layout_groups(layout, splits, frames, camera)
    if not prefix:
        return groups
    return [(g, ((prefix + rel, data) for rel, data in entries)) for g, entries in groups]


def _layout_groups(layout: str, splits, frames, camera: dict) -> list[Group]:
    write = _WRITERS.get(layout)
    if write is None:
        raise ValueError(f"unknown layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    fmt = get_format(layout)
    if fmt.require is not None:
        fmt.require(f"hgloc synth --layout {layout}")  # before any rendering
    return write(splits, frames, camera)


def group_files(files: Mapping[str, bytes]) -> list[Group]:
    """Return ``{relative name: bytes}`` as groups: top-level files, then one per folder.

    Args:
        files: the files' contents by their ``/``-separated path in the output.

    Returns:
        ``[(top-level folder, [(name, bytes), ...]), ...]``: first ``""`` (the top-level
        files), then the folders in sorted order.
    """
    groups: dict[str, list[tuple[str, bytes]]] = {"": []}
    for rel, data in files.items():
        head = rel.split("/")[0] if "/" in rel else ""
        groups.setdefault(head, []).append((rel, data))
    return [(name, groups[name]) for name in sorted(groups)]


def _zip_info(name: str, compress: int = zipfile.ZIP_STORED) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
    info.compress_type = compress
    is_dir = name.endswith("/")
    info.external_attr = ((0o40755 if is_dir else 0o100644) << 16) | (0x10 if is_dir else 0)
    return info


def _zip_add(archive: zipfile.ZipFile, name: str, data: bytes = b"") -> None:
    # PNGs and nested zips are already compressed; deflating them again only costs time.
    stored = name.endswith((".png", ".zip", "/"))
    archive.writestr(_zip_info(name, zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED), data)


def _write_zip(partial: Path, scene: str, groups: list[Group], nested: bool, deflate) -> None:
    inner = partial.with_name(f"{partial.name}.seq")
    try:
        with zipfile.ZipFile(partial, "w") as outer:
            outer.comment = ZIP_COMMENT
            _zip_add(outer, f"{scene}/")
            for group, entries in groups:
                if not nested or not group:
                    for rel, data in entries:
                        _zip_add(outer, f"{scene}/{rel}", data)
                    continue
                with zipfile.ZipFile(inner, "w") as archive:
                    _zip_add(archive, f"{group}/")
                    for rel, data in entries:
                        _zip_add(archive, rel, data)
                method = zipfile.ZIP_DEFLATED if group in deflate else zipfile.ZIP_STORED
                info = _zip_info(f"{scene}/{group}.zip", method)
                info.file_size = inner.stat().st_size  # lets zipfile pick zip64 when needed
                with open(inner, "rb") as src, outer.open(info, "w") as dst:
                    shutil.copyfileobj(src, dst, 1 << 20)
    finally:
        inner.unlink(missing_ok=True)


def _write_folder(partial: Path, groups: list[Group]) -> None:
    partial.mkdir()
    names = []
    for _, entries in groups:
        for rel, data in entries:
            path = partial / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
            names.append(rel)
    marker = {"written_by": "hgloc synth", "files": sorted(names)}
    (partial / MARKER).write_text(json.dumps(marker, indent=1) + "\n")


def _listed(target: Path) -> set[str] | None:
    try:
        files = json.loads((target / MARKER).read_text(encoding="utf-8"))["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return {str(f) for f in files} if isinstance(files, list) else None


def replace_problem(target) -> str | None:
    """Return why an existing ``target`` may not be replaced by :func:`write_tree`, or None.

    A folder must hold :data:`MARKER` and no file it does not list; a file must be an
    archive whose comment is :data:`ZIP_COMMENT`. Anything else (a real scene) is refused.

    Args:
        target: the scene folder or archive about to be written; a missing one may be.
    """
    target = Path(target)
    if target.is_symlink() or not target.exists():
        return None if not target.is_symlink() else f"{target}: is a symlink"
    if target.is_file():
        try:
            with zipfile.ZipFile(target) as z:
                if z.comment == ZIP_COMMENT:
                    return None
        except (OSError, zipfile.BadZipFile):
            pass
        return (
            f"{target}: is not an archive hgloc synth wrote (no {ZIP_COMMENT.decode()!r} comment)"
        )
    listed = _listed(target)
    if listed is None:
        return f"{target}: has no {MARKER} marker: not a scene hgloc synth wrote"
    for path in sorted(target.rglob("*")):
        rel = path.relative_to(target).as_posix()
        if rel != MARKER and (path.is_symlink() or not path.is_dir()) and rel not in listed:
            return f"{target}: holds {rel}, which hgloc synth did not write"
    return None


def write_tree(
    target: str | os.PathLike,
    groups: list[Group],
    container: str = "folder",
    *,
    deflate: Iterable[str] = (),
) -> Path:
    """Write groups of files to ``target`` atomically, replacing what was there; return it.

    Args:
        target: ``.../<scene>`` (a folder) or ``.../<scene>.zip``.
        groups: ``(group, entries)`` pairs, e.g. from :func:`layout_groups` or
            :func:`group_files`.
        container: ``folder`` (files at ``target/<name>``), ``zip`` (members
            ``<scene>/<name>``) or ``nested-zip`` (top-level files as members
            ``<scene>/<name>``, every other group as a nested archive ``<scene>/<group>.zip``
            whose members keep their names ``<group>/...``: 7-Scenes' official layout).
        deflate: groups whose nested archive is stored deflated in the outer one (the
            official archives store them uncompressed; the tests read both).

    Raises:
        HglocError: ``target`` exists and is not a tree this writer wrote
            (:func:`replace_problem`); nothing is touched.
    """
    if container not in CONTAINERS:
        raise ValueError(f"unknown container {container!r}: expected one of {CONTAINERS}")
    target = Path(target)
    problem = replace_problem(target)
    if problem is not None:
        raise HglocError(f"{problem}; refusing to replace it (move it away or choose another name)")
    target.parent.mkdir(parents=True, exist_ok=True)
    scene = target.stem if container != "folder" else target.name
    partial = target.with_name(f".{target.name}.partial-{os.getpid()}")
    old = target.with_name(f".{target.name}.old-{os.getpid()}")
    shutil.rmtree(partial, ignore_errors=True)
    partial.unlink(missing_ok=True)
    try:
        if container == "folder":
            _write_folder(partial, groups)
        else:
            _write_zip(partial, scene, groups, container == "nested-zip", set(deflate))
        # A directory cannot be replaced in one step: move the old one aside first.
        if target.is_dir() and not target.is_symlink():
            os.replace(target, old)
        os.replace(partial, target)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        if partial.is_dir():
            shutil.rmtree(partial, ignore_errors=True)
        else:
            partial.unlink(missing_ok=True)
    return target


#: The writer of each dataset format's layout (keyed by its registered name):
#: ``write(splits, frames, camera) -> groups``.
_WRITERS: dict[str, Callable[..., list[Group]]] = {
    "7scenes": lambda splits, frames, camera: _sevenscenes(splits, frames),
    "cambridge": lambda splits, frames, camera: _cambridge(splits, frames),
    "colmap": lambda splits, frames, cam: _colmap(splits, frames, cam["K"], cam["image_size"]),
    "poses": lambda splits, frames, camera: _poses(splits, frames),
    "12scenes": lambda splits, frames, cam: _twelvescenes(
        splits, frames, cam["K"], cam["image_size"]
    ),
}
#: ``hgloc synth --layout`` values: the dataset formats a scene can be written in (registry
#: order).
LAYOUTS = tuple(desc.name for desc in registered() if desc.name in _WRITERS)
