"""The prepared-scene schema, read and written here: manifests and HDF5 shards.

A prepared scene is ``ROOT/<scene>/manifest.json`` plus shards ``ROOT/<scene>/<split>-NNNNN.h5``
(``docs/data-format.md``). Each shard holds ``images (N, H, W, 3) uint8`` (RGB, one image
per chunk), ``q (N, 4) float32`` (wxyz, ``w >= 0``), ``t (N, 3) float32`` (camera centre;
``world_from_cam``), ``seq (N,)`` and ``frame (N,)`` int32, and with ``--depth`` also
``depth (N, H, W) uint16`` (millimetres, 0 invalid), with several pose sets (``prepare
--pose-source``, schema 2) also ``poses/<source>/q``, ``t`` and ``f (N,) float32`` (the
RGB focal, NaN when the source gives none) per set, plus the attributes written by
:meth:`ShardWriter.finish`. :func:`hgloc.data.prepare.pipeline.prepare` writes through
:class:`ShardWriter` and :func:`write_manifest`; :class:`hgloc.data.ShardDataset` reads
through :func:`load_manifest`, :func:`open_shard` and :func:`check_shard`.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from hgloc.core.atomic import atomic_write
from hgloc.core.errors import DataError
from hgloc.data.prepare.manifest_check import check_manifest, read_manifest_json

__all__ = [
    "MANIFEST_NAME",
    "SCHEMA_VERSION",
    "POSE_SETS",
    "READABLE_VERSIONS",
    "SHARD_RE",
    "ShardMeta",
    "ShardWriter",
    "check_shard",
    "is_manifest",
    "is_shard",
    "list_prepared_scenes",
    "load_manifest",
    "open_shard",
    "pose_sources",
    "read_pose_set",
    "read_shard_summary",
    "shard_name",
    "shard_poses",
    "write_manifest",
]

#: Version of the manifest and shard layout; bumped on any incompatible change (2: pose
#: sets, ``poses/<source>/...`` and the manifest's ``pose_sources``).
SCHEMA_VERSION = 2
#: Versions this hgloc reads (version 1 shards have one pose set, ``original``).
READABLE_VERSIONS = (1, 2)
#: The HDF5 group holding one group of ``q``, ``t``, ``f`` per pose set.
POSE_SETS = "poses"
MANIFEST_NAME = "manifest.json"
#: Keys every manifest has (``dataset``, ``units``, ``default_beta`` and ``names`` came
#: later and are optional when reading: a manifest without them is 7-Scenes in metres).
MANIFEST_KEYS = (
    "schema_version",
    "scene",
    "image_size",
    "mean",
    "std",
    "splits",
    "skipped",
    "source",
)
#: Shard datasets and their dtypes (None: any integer type).
DATASETS = {"images": np.uint8, "q": np.float32, "t": np.float32, "seq": None, "frame": None}
SHARD_RE = re.compile(r"^(train|test)-\d{5}\.h5$")


def shard_name(split: str, index: int) -> str:
    """Return the file name of shard ``index`` of ``split`` (``train-00000.h5``).

    Args:
        split: ``train`` or ``test``.
        index: the shard's 0-based index within its split.
    """
    return f"{split}-{index:05d}.h5"


# -- manifests ------------------------------------------------------------------------------


def load_manifest(root: str | os.PathLike, scene: str) -> dict:
    """Return the manifest of prepared scene ``scene`` under ``root``, checked.

    Args:
        root: the ``prepare`` output folder.
        scene: the scene's name (its folder under ``root``).

    Raises:
        DataError: naming the file, when it is missing, not JSON, of another schema version,
            lacks a required key or holds a value that cannot be trusted
            (:func:`~hgloc.data.prepare.manifest_check.check_manifest`: shard paths, frame
            counts, mean/std, depth camera), naming the key.
    """
    path = Path(root) / scene / MANIFEST_NAME
    if not path.is_file():
        found = list_prepared_scenes(root) if Path(root).is_dir() else []
        raise DataError(
            f"no manifest {path}: scene {scene!r} is not prepared (or its preparation did not "
            f"finish); run `hgloc prepare`. Prepared scenes in {root}: {', '.join(found) or 'none'}"
        )
    manifest = read_manifest_json(path)
    if not isinstance(manifest, dict):
        raise DataError(f"{path}: not an hgloc manifest (a JSON object expected)")
    version = manifest.get("schema_version")
    if version not in READABLE_VERSIONS:
        raise DataError(
            f"{path}: schema_version {version!r}, this hgloc reads {_versions()}: "
            "re-run `hgloc prepare` into a fresh folder"
        )
    missing = [k for k in MANIFEST_KEYS if k not in manifest]
    if missing:
        raise DataError(f"{path}: manifest lacks key(s) {', '.join(missing)}")
    check_manifest(path, manifest)
    return manifest


def _versions() -> str:
    return ", ".join(map(str, READABLE_VERSIONS))


def pose_sources(manifest: dict) -> list[str]:
    """Return the pose sets of a prepared scene, the shards' ``q``/``t`` first.

    A manifest without ``pose_sources`` (one pose set, any schema version) has ``original``.

    Args:
        manifest: a scene's manifest (:func:`load_manifest`).
    """
    return list(manifest.get("pose_sources") or ["original"])


def list_prepared_scenes(root: str | os.PathLike) -> list[str]:
    """Return the sorted names of the scenes under ``root`` that have a manifest.

    Args:
        root: the ``prepare`` output folder; a missing one has no scenes.
    """
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if (p / MANIFEST_NAME).is_file())


def is_manifest(path: Path) -> bool:
    """Whether ``path`` is a manifest that prepare wrote (a JSON object with its keys).

    Args:
        path: the file to look at (an unreadable or missing one is not a manifest).
    """
    try:
        m = read_manifest_json(path)
    except DataError:
        return False
    return isinstance(m, dict) and {"schema_version", "scene", "splits"} <= m.keys()


def write_manifest(path: Path, manifest: dict) -> None:
    """Write ``manifest`` atomically, and only when its text changes.

    Args:
        path: the manifest file (``ROOT/<scene>/manifest.json``).
        manifest: the manifest, written as indented JSON.

    Raises:
        HglocError: ``path`` exists and is not a manifest prepare wrote (it is not replaced).
    """
    text = json.dumps(manifest, indent=2) + "\n"
    with contextlib.suppress(OSError, UnicodeDecodeError):
        if path.is_file() and path.read_text() == text:
            return
    atomic_write(
        path, lambda tmp: tmp.write_text(text), is_ours=is_manifest, what="an hgloc manifest"
    )


# -- shards: reading --------------------------------------------------------------------------


def is_shard(path: Path) -> bool:
    """Whether ``path`` is an HDF5 shard that prepare wrote (its schema attributes).

    Args:
        path: the file to look at (an unreadable, missing or non-HDF5 one is not a shard).
    """
    try:
        with h5py.File(path, "r") as f:
            return "schema_version" in f.attrs and "fingerprint" in f.attrs
    except Exception:  # not HDF5, unreadable, a folder...
        return False


def open_shard(path: Path, rebuild: str = "`hgloc prepare`") -> h5py.File:
    """Return a shard opened read-only; ``rebuild`` is the command that rebuilds it.

    Args:
        path: the shard file.
        rebuild: the command the messages give for rebuilding it.

    Raises:
        DataError: naming it when missing, damaged (an HDF5 file cut short or corrupted;
            ``prepare`` rewrites just those shards) or not HDF5.
    """
    if not path.is_file():
        raise DataError(f"missing shard {path}: rebuild it with {rebuild}")
    try:
        return h5py.File(path, "r")
    except OSError as err:
        hdf5 = False
        with contextlib.suppress(OSError), open(path, "rb") as f:
            hdf5 = f.read(8) == b"\x89HDF\r\n\x1a\n"
        if hdf5 or "truncated file" in str(err):
            raise DataError(
                f"{path}: damaged shard (cut short or corrupted: {err}); remove it "
                f"and rebuild it with {rebuild}"
            ) from None
        raise DataError(f"{path}: not a readable HDF5 shard ({err})") from None


def check_shard(f: h5py.File, expected_frames: int | None = None) -> int:
    """Return the frame count of an open shard after checking its schema and datasets.

    Args:
        f: the open shard (:func:`open_shard`).
        expected_frames: the frame count the manifest gives for it; None: not checked.

    Raises:
        DataError: naming the file, for a foreign file, another schema version, or missing,
            mistyped or inconsistent datasets.
    """
    name = f.filename
    version = f.attrs.get("schema_version")
    if version is None:
        raise DataError(f"{name}: not an hgloc shard (no schema_version attribute)")
    if int(version) not in READABLE_VERSIONS:
        raise DataError(f"{name}: shard schema_version {version}, this hgloc reads {_versions()}")
    for key, dtype in DATASETS.items():
        if key not in f or not isinstance(f[key], h5py.Dataset):
            raise DataError(f"{name}: shard lacks the dataset {key!r}")
        if dtype is not None and f[key].dtype != dtype:
            raise DataError(
                f"{name}: dataset {key!r} has dtype {f[key].dtype}, expected {np.dtype(dtype)}"
            )
    n = f["images"].shape[0]
    shapes = {"images": (n, None, None, 3), "q": (n, 4), "t": (n, 3), "seq": (n,), "frame": (n,)}
    for key, want in shapes.items():
        got = f[key].shape
        if len(got) != len(want) or any(w is not None and g != w for g, w in zip(got, want)):
            raise DataError(f"{name}: dataset {key!r} has shape {got}, expected {want} (None: any)")
    if expected_frames is not None and n != expected_frames:
        raise DataError(
            f"{name}: holds {n} frames, the manifest says {expected_frames}: re-run `hgloc prepare`"
        )
    return n


def read_pose_set(f: h5py.File, source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(q (N, 4), t (N, 3), f (N,))`` float32 of pose set ``source`` of an open shard.

    ``q`` wxyz, ``t`` the camera centre (camera-to-world), ``f`` the RGB focal length in
    pixels (NaN where the source gives none).

    Args:
        f: the open shard.
        source: the pose set's name (one of the manifest's ``pose_sources``).

    Raises:
        DataError: naming the file, when the shard lacks the set or it has the wrong shape.
    """
    n = f["images"].shape[0]
    out = []
    for key, shape in (("q", (n, 4)), ("t", (n, 3)), ("f", (n,))):
        path = f"{POSE_SETS}/{source}/{key}"
        if path not in f or not isinstance(f[path], h5py.Dataset):
            raise DataError(f"{f.filename}: shard lacks the pose set {source!r} ({path})")
        if f[path].shape != shape or f[path].dtype != np.float32:
            raise DataError(
                f"{f.filename}: dataset {path!r} is {f[path].dtype} {f[path].shape}, "
                f"expected float32 {shape}"
            )
        out.append(f[path][()])
    return out[0], out[1], out[2]


def _summary(f: h5py.File, attrs) -> dict:
    return {
        "file": Path(str(f.filename)).name,
        "frames": int(f["q"].shape[0]),
        "fingerprint": str(attrs["fingerprint"]),
        "image_size": [int(v) for v in attrs["image_size"]],
        "source_size": [int(v) for v in attrs["source_size"]],
        "sum": [int(v) for v in attrs["pixel_sum"]],
        "sumsq": [int(v) for v in attrs["pixel_sumsq"]],
        "count": int(attrs["pixel_count"]),
        "skipped": json.loads(attrs["skipped"]),
    }


def read_shard_summary(path: Path, fingerprint: str) -> dict | None:
    """Return the summary of an existing shard with ``fingerprint``, else None.

    The summary: ``file``, ``frames``, ``fingerprint``, ``image_size``, ``source_size``,
    ``sum``/``sumsq``/``count`` (pixel statistics) and ``skipped`` (its skipped frames).
    None also when the file is missing, unreadable, of another schema version or damaged:
    the shard is then rewritten.

    Args:
        path: the shard file.
        fingerprint: the fingerprint the shard must carry to be reused (of its frames and
            options).
    """
    if not path.is_file():
        return None
    try:
        with h5py.File(path, "r") as f:
            a = f.attrs
            if a.get("schema_version") != SCHEMA_VERSION or a.get("fingerprint") != fingerprint:
                return None
            info = _summary(f, a)
    except (OSError, KeyError, ValueError):
        return None
    info["file"] = path.name
    return info


def shard_poses(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(q (N, 4), t (N, 3))`` float32 of a shard, without reading its images.

    Args:
        path: the shard file.

    Raises:
        DataError: the shard is missing, damaged or not HDF5 (:func:`open_shard`).
    """
    with open_shard(path) as f:
        return f["q"][()], f["t"][()]


# -- shards: writing --------------------------------------------------------------------------


@dataclass(frozen=True)
class ShardMeta:
    """What a shard says about itself besides its frames."""

    scene: str
    split: str
    index: int
    fingerprint: str


class ShardWriter:
    """Appends frames to one shard, whose datasets are created at the first frame's size."""

    def __init__(
        self,
        f: h5py.File,
        capacity: int,
        meta: ShardMeta,
        *,
        compression: str = "none",
        depth: bool = False,
        pose_sources: tuple[str, ...] = (),
    ):
        """Prepare to write a shard; nothing is written before the first frame.

        Args:
            f: the open (new) HDF5 file.
            capacity: most frames (datasets are created this long, then trimmed).
            meta: the shard's scene, split, index and fingerprint.
            compression: ``none``, ``lzf`` or ``gzip`` for images and depth.
            depth: whether frames carry depth maps.
            pose_sources: the pose sets of each frame (``res["pose_sets"]``: ``{source: (q,
                t, f)}``), stored under ``poses/<source>/``; empty for one pose set.
        """
        self.f, self.cap, self.meta, self.n = f, max(capacity, 1), meta, 0
        self.compression, self.depth = compression, depth
        self.pose_sources = tuple(pose_sources)
        self.created = False
        self.sums = np.zeros((2, 3), np.int64)
        self.skipped: list[dict] = []

    def _create(self, h: int, w: int) -> None:
        f, cap = self.f, self.cap
        comp = None if self.compression == "none" else self.compression
        chunked = h > 0 and w > 0
        img = (
            {"chunks": (1, h, w, 3), "maxshape": (None, h, w, 3), "compression": comp}
            if chunked
            else {}
        )
        f.create_dataset("images", shape=(cap if chunked else 0, h, w, 3), dtype=np.uint8, **img)
        if self.depth:
            d = (
                {"chunks": (1, h, w), "maxshape": (None, h, w), "compression": comp}
                if chunked
                else {}
            )
            f.create_dataset("depth", shape=(cap if chunked else 0, h, w), dtype=np.uint16, **d)
        for name, shape, dtype in (("q", (4,), np.float32), ("t", (3,), np.float32)):
            f.create_dataset(name, shape=(cap, *shape), maxshape=(None, *shape), dtype=dtype)
        for name in ("seq", "frame"):
            f.create_dataset(name, shape=(cap,), maxshape=(None,), dtype=np.int32)
        for source in self.pose_sources:
            for name, shape in (("q", (4,)), ("t", (3,)), ("f", ())):
                f.create_dataset(
                    f"{POSE_SETS}/{source}/{name}",
                    shape=(cap, *shape),
                    maxshape=(None, *shape),
                    dtype=np.float32,
                )
        self.created = True

    def add(self, res: dict, seq: int, frame: int) -> None:
        """Append one frame; the first one sets the size of the image and depth datasets.

        Args:
            res: the decoded frame: ``image`` (H, W, 3) uint8, ``q`` (4,) and ``t`` (3,)
                (camera-to-world, wxyz), the image's per-channel pixel ``sum``/``sumsq``
                (:func:`~hgloc.data.prepare.stats.pixel_sums`), with depth ``depth`` (H, W)
                uint16 millimetres, and with several pose sets ``pose_sets``.
            seq: the frame's sequence number.
            frame: the frame's number within its sequence.
        """
        if not self.created:
            self._create(*res["image"].shape[:2])
        i, f = self.n, self.f
        f["images"][i] = res["image"]
        if self.depth:
            f["depth"][i] = res["depth"]
        f["q"][i], f["t"][i] = res["q"], res["t"]
        f["seq"][i], f["frame"][i] = seq, frame
        for source in self.pose_sources:
            for name, value in zip("qtf", res["pose_sets"][source]):
                f[f"{POSE_SETS}/{source}/{name}"][i] = value
        self.sums += np.stack([res["sum"], res["sumsq"]])
        self.n += 1

    def skip(self, entry: dict) -> None:
        """Record a frame left out; the list is the shard's ``skipped`` attribute.

        Args:
            entry: ``{split, seq, frame, file, reason}`` of the frame.
        """
        self.skipped.append(entry)

    def finish(self, image_size: tuple[int, int], source_size: tuple[int, int] | None) -> dict:
        """Trim the datasets, write the attributes and return the shard's summary.

        Args:
            image_size: ``(h, w)`` of the stored images, pixels (``(0, 0)`` when no frame was
                kept; the datasets are then created empty).
            source_size: ``(H, W)`` of the source images, pixels; None when no frame was kept
                (stored as ``(0, 0)``).

        Returns:
            The summary :func:`read_shard_summary` returns for the file.
        """
        if not self.created:
            self._create(*image_size)
        datasets: list[h5py.Dataset] = []
        self.f.visititems(
            lambda _, obj: datasets.append(obj) if isinstance(obj, h5py.Dataset) else None
        )
        for ds in datasets:
            if ds.maxshape[0] is None:
                ds.resize(self.n, axis=0)
        m = self.meta
        attrs = {
            "schema_version": SCHEMA_VERSION,
            "scene": m.scene,
            "split": m.split,
            "shard_index": m.index,
            "fingerprint": m.fingerprint,
            "image_size": np.array(image_size, np.int64),
            "source_size": np.array(source_size or (0, 0), np.int64),
            "pixel_sum": self.sums[0],
            "pixel_sumsq": self.sums[1],
            "pixel_count": np.int64(self.n * image_size[0] * image_size[1]),
            "skipped": json.dumps(self.skipped),
            "depth": self.depth,
        }
        self.f.attrs.update(attrs)
        return _summary(self.f, attrs)
