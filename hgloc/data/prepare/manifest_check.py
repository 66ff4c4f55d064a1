r"""A manifest is untrusted input: every value train, eval and score act on, checked.

A ``manifest.json`` may have been edited by hand or come with a downloaded dataset, so
:func:`hgloc.data.prepare.schema.load_manifest` checks what the readers act on before
anything is opened (docs/security.md):

- shard ``file`` entries are plain names of ``.h5`` files in the scene folder (no ``/``,
  ``\``, ``..`` or absolute path: a manifest never makes hgloc open a file elsewhere);
- each split's ``frames`` is the sum of its shards' ``frames`` (whole numbers, >= 0);
- ``image_size`` is two positive whole numbers, ``mean`` and ``std`` three finite numbers
  each, ``std > 0`` (a NaN mean would otherwise surface as a diverged training);
- ``source_image_size``, ``default_beta`` and ``pose_sources``, where present, are two
  positive whole numbers, a finite number > 0 and a list of distinct plain names;
- a registered ``depth`` block has finite intrinsics with ``fx, fy > 0`` and a rigid
  ``label_from_color`` (4x4, orthonormal rotation with determinant +1, last row 0 0 0 1).

Every refusal is a :class:`~hgloc.core.errors.DataError` naming the manifest and the key
(``splits.train.shards[0].file``).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from hgloc.core.errors import DataError

__all__ = ["MAX_MANIFEST_BYTES", "check_manifest", "check_shard_file", "read_manifest_json"]

#: Largest manifest read (a real one is a few KB; names of 100,000 frames a few MB).
MAX_MANIFEST_BYTES = 64 << 20
#: Tolerance of the rigid-transform check (float64 values written by json, 1e-6 is loose).
_RIGID_TOL = 1e-6
#: A pose set's name (``original``, ``dslam``, ``sfm``): it names an HDF5 group.
_SOURCE_RE = re.compile(r"^[A-Za-z0-9_-]+$")


def read_manifest_json(path: Path):
    """Return the parsed JSON of manifest ``path`` (a regular file), read with bounds.

    Args:
        path: the manifest file.

    Raises:
        DataError: naming ``path``: larger than :data:`MAX_MANIFEST_BYTES`, unreadable, not
            UTF-8 JSON, or nested too deeply for the parser.
    """
    try:
        size = path.stat().st_size
        if size > MAX_MANIFEST_BYTES:
            raise DataError(
                f"{path}: {size} bytes, more than a manifest's "
                f"{MAX_MANIFEST_BYTES} (not an hgloc manifest)"
            )
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise DataError(f"{path}: unreadable manifest ({err})") from None
    except RecursionError:
        raise DataError(f"{path}: unreadable manifest (JSON nested too deeply)") from None


def _fail(path, key: str, problem: str):
    raise DataError(
        f"{path}: {key}: {problem}; the manifest was edited or damaged: "
        "prepare the scene again with `hgloc prepare`"
    )


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _whole(path, key: str, v, low: int = 0) -> int:
    if not isinstance(v, int) or isinstance(v, bool) or v < low:
        _fail(path, key, f"{v!r} is not a whole number >= {low}")
    return v


def _finite(path, key: str, values, n: int, positive: bool = False) -> list[float]:
    if not isinstance(values, list) or len(values) != n or not all(map(_is_number, values)):
        _fail(path, key, f"{values!r} is not a list of {n} numbers")
    for v in values:
        if not math.isfinite(v) or (positive and v <= 0):
            _fail(
                path,
                key,
                f"{values!r} holds {v!r} (finite{' and > 0' if positive else ''} values expected)",
            )
    return values


def check_shard_file(path, key: str, name) -> str:
    """Return shard file name ``name`` after checking it is a plain ``.h5`` name.

    Args:
        path: the manifest, for the message.
        key: the entry's key in the manifest, for the message
            (``splits.train.shards[0].file``).
        name: the entry's value, the shard's file name as the manifest gives it.

    Raises:
        DataError: naming manifest ``path`` and ``key``, for a path that could leave the
            scene folder (separators, ``..``, absolute) or is not a ``.h5`` name.
    """
    if (
        not isinstance(name, str)
        or not name
        or "/" in name
        or "\\" in name
        or "\0" in name
        or name in (".", "..")
        or Path(name).is_absolute()
        or not name.endswith(".h5")
    ):
        _fail(
            path,
            key,
            f"{name!r} is not a shard file name in the scene folder (a plain "
            "NAME.h5 expected, no folder)",
        )
    return name


def _check_split(path, split: str, entry) -> None:
    key = f"splits.{split}"
    if not isinstance(entry, dict) or not isinstance(entry.get("shards"), list):
        _fail(path, key, "not an object with a list of shards")
    total = 0
    for i, shard in enumerate(entry["shards"]):
        sk = f"{key}.shards[{i}]"
        if not isinstance(shard, dict):
            _fail(path, sk, "not an object")
        check_shard_file(path, f"{sk}.file", shard.get("file"))
        total += _whole(path, f"{sk}.frames", shard.get("frames"))
    frames = _whole(path, f"{key}.frames", entry.get("frames"))
    if frames != total:
        _fail(path, f"{key}.frames", f"says {frames} frames, its shards list {total}")
    names = entry.get("names")
    if names is not None and (
        not isinstance(names, list)
        or len(names) != frames
        or not all(isinstance(n, str) for n in names)
    ):
        _fail(path, f"{key}.names", f"not a list of {frames} frame names")


def _check_rigid(path, key: str, m) -> None:
    try:
        a = np.asarray(m, dtype=np.float64)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape != (4, 4) or not np.isfinite(a).all():
        _fail(path, key, "not a 4x4 matrix of finite numbers")
    r = a[:3, :3]
    if not np.allclose(a[3], [0, 0, 0, 1], atol=_RIGID_TOL):
        _fail(path, key, f"last row {a[3].tolist()}, expected [0, 0, 0, 1] (a rigid transform)")
    if not np.allclose(r.T @ r, np.eye(3), atol=_RIGID_TOL) or np.linalg.det(r) < 0:
        _fail(
            path,
            key,
            "its rotation is not orthonormal with determinant +1 (a rigid transform expected)",
        )


def _check_depth(path, block) -> None:
    if not isinstance(block, dict) or block.get("registered") is not True:
        return  # no usable depth: depth_camera says so when depth is asked for
    k = block.get("intrinsics")
    if not isinstance(k, dict):
        _fail(path, "depth.intrinsics", "missing or not an object")
    for name in ("fx", "fy", "cx", "cy"):
        v = k.get(name)
        if not _is_number(v) or not math.isfinite(v) or (name in ("fx", "fy") and v <= 0):
            want = "finite and > 0" if name in ("fx", "fy") else "finite"
            _fail(path, f"depth.intrinsics.{name}", f"{v!r} (a number {want} expected)")
    _check_rigid(path, "depth.label_from_color", block.get("label_from_color"))


def check_manifest(path, manifest: dict) -> None:
    """Check the values of a manifest that has every required key (see the module doc).

    Args:
        path: the manifest's file, for messages.
        manifest: its parsed JSON object.

    Raises:
        DataError: naming ``path`` and the key at fault.
    """
    size = manifest["image_size"]
    if not isinstance(size, list) or len(size) != 2:
        _fail(path, "image_size", f"{size!r} is not [H, W]")
    for i, v in enumerate(size):
        _whole(path, f"image_size[{i}]", v, low=1)
    _finite(path, "mean", manifest["mean"], 3)
    _finite(path, "std", manifest["std"], 3, positive=True)
    splits = manifest["splits"]
    if not isinstance(splits, dict):
        _fail(path, "splits", "not an object")
    for split, entry in splits.items():
        _check_split(path, split, entry)
    if "depth" in manifest:
        _check_depth(path, manifest["depth"])
    _check_optional(path, manifest)


def _check_optional(path, manifest: dict) -> None:
    """The keys later hgloc versions added: checked when present."""
    if "source_image_size" in manifest:
        size = manifest["source_image_size"]
        if not isinstance(size, list) or len(size) != 2:
            _fail(path, "source_image_size", f"{size!r} is not [H, W]")
        for i, v in enumerate(size):
            _whole(path, f"source_image_size[{i}]", v, low=1)
    if "default_beta" in manifest:
        _finite(path, "default_beta", [manifest["default_beta"]], 1, positive=True)
    sources = manifest.get("pose_sources")
    if sources is not None and (
        not isinstance(sources, list)
        or not sources
        or len(set(map(str, sources))) != len(sources)
        or not all(isinstance(v, str) and _SOURCE_RE.match(v) for v in sources)
    ):
        _fail(path, "pose_sources", f"{sources!r} is not a list of distinct pose-set names")
