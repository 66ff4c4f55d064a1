"""The reference features of a prepared scene, cached in one HDF5 file beside its shards.

``DIR/<scene>/features-<kind>-<max_keypoints>.h5`` (:func:`cache_path`) holds, for every
training frame in shard order, the keypoints that lifted to a 3D point
(:func:`hgloc.refine.lifting.lift_keypoints`) and their descriptors and colour-camera points:

- attributes ``format`` (:data:`FORMAT`), ``version``, ``scene``, ``data_fingerprint``
  (:func:`hgloc.checkpoint.data_fingerprint` of the manifest's training split it was built
  from, :func:`hgloc.refine.build.train_fingerprint`),
  ``features``, ``detector`` (the kornia module and backend), ``max_keypoints``, ``edge``;
- ``offsets (R + 1,) int64``: frame ``i``'s rows are ``offsets[i]:offsets[i + 1]``;
- ``keypoints (N, 2) float32`` ``(u, v)`` pixels, ``descriptors (N, D) float16``,
  ``points (N, 3) float32`` metres in the frame's colour camera (so one cache serves every
  pose set of the scene), ``seq (R,)``, ``frame (R,)`` int64.

The file is written atomically (:func:`hgloc.core.atomic.atomic_write`): it is complete or
absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

from hgloc.core.atomic import atomic_write
from hgloc.core.errors import DataError, WriteError

__all__ = ["FORMAT", "VERSION", "cache_path", "is_cache", "read_cache", "write_cache"]

FORMAT = "hgloc-refine-features"
VERSION = 1
_ARRAYS = ("offsets", "keypoints", "descriptors", "points", "seq", "frame")


def cache_path(data_root, scene: str, features: str, max_keypoints: int) -> Path:
    """Return ``data_root/scene/features-<features>-<max_keypoints>.h5``.

    Args:
        data_root: the ``hgloc prepare`` output folder.
        scene: the scene's folder name.
        features: the features' kind (:data:`hgloc.refine.features.FEATURES`).
        max_keypoints: keypoints per image the features were extracted with.
    """
    return Path(data_root) / scene / f"features-{features}-{int(max_keypoints)}.h5"


def is_cache(path: Path) -> bool:
    """Whether ``path`` is a reference feature cache (one hgloc may replace).

    Args:
        path: the file to test: an HDF5 file whose ``format`` attribute is :data:`FORMAT`.
    """
    try:
        with h5py.File(path, "r") as f:
            return f.attrs.get("format") == FORMAT
    except Exception:  # not HDF5, unreadable, a folder
        return False


def write_cache(path: Path, attrs: dict, arrays: dict[str, np.ndarray]) -> Path:
    """Write a cache file atomically; ``arrays`` has every name of the module doc.

    Args:
        path: the cache file (:func:`cache_path`); an existing one must be a cache.
        attrs: the attributes besides ``format`` and ``version``: ``scene``,
            ``data_fingerprint``, ``features``, ``detector``, ``max_keypoints``, ``edge``.
        arrays: name -> array for every array of the layout (``offsets`` to ``frame``).

    Returns:
        ``path``.

    Raises:
        DataError: the folder cannot be written (read-only data): names the file.
        DiskFullError: no space left (:func:`hgloc.core.atomic.atomic_write`); nothing is
            left behind.
    """

    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            f.attrs.update({"format": FORMAT, "version": VERSION, **attrs})
            for name in _ARRAYS:
                f.create_dataset(name, data=arrays[name])

    try:
        return atomic_write(path, write, is_ours=is_cache, what="a reference feature cache")
    except WriteError as err:  # no permission, a read-only file system, ...
        why = os.strerror(err.errno) if err.errno else str(err)
        raise DataError(
            f"{path}: cannot write the reference feature cache ({why}); the "
            "features are computed once per scene and kept beside its shards: make the folder "
            "writable, or prepare the scene into one that is"
        ) from err


def read_cache(path: Path, scene: str, fingerprint: str, settings: dict) -> dict | None:
    """Return the cache's arrays (``descriptors`` read into memory), or None when stale.

    Stale: built from other data (another ``data_fingerprint``), with other ``settings``
    (``features``, ``detector``, ``max_keypoints``, ``edge``) or by another cache version.

    Args:
        path: the cache file.
        scene: the scene it must be of.
        fingerprint: the training split's fingerprint it must have been built from
            (:func:`hgloc.refine.build.train_fingerprint`).
        settings: the attributes it must have, ``{name: value}``.

    Raises:
        DataError: the file is not a cache, or is one of another scene.
    """
    if not is_cache(path):
        raise DataError(f"{path}: not a reference feature cache of hgloc; move it away")
    with h5py.File(path, "r") as f:
        got = f.attrs.get("scene")
        if got != scene:
            raise DataError(
                f"{path}: a reference feature cache of scene {got!r}, not {scene!r}; remove it"
            )
        same = (
            int(f.attrs.get("version", -1)) == VERSION
            and f.attrs.get("data_fingerprint") == fingerprint
        )
        same = same and all(_same(f.attrs.get(k), v) for k, v in settings.items())
        if not same:
            return None
        missing = [name for name in _ARRAYS if name not in f]
        if missing:
            raise DataError(f"{path}: reference feature cache lacks {missing}; remove it")
        return {name: f[name][()] for name in _ARRAYS}


def _same(stored, wanted) -> bool:
    if isinstance(wanted, float):
        return stored is not None and float(stored) == wanted
    if isinstance(wanted, int):
        return stored is not None and int(stored) == wanted
    return stored == wanted
