"""Reference features computed from frames, and read from or written to a scene's cache.

The helpers behind :meth:`hgloc.refine.references.ReferenceSet.open` and
:meth:`~hgloc.refine.references.ReferenceSet.from_frames`: one frame's lifted features
(:func:`frame_arrays`), many packed into the cache layout (:func:`pack`,
:mod:`hgloc.refine.cache`), and a prepared scene's training split opened with its cache
checked, reused or rebuilt (:func:`open_arrays`).
"""

from __future__ import annotations

import numpy as np
import torch

from hgloc.checkpoint import data_fingerprint
from hgloc.core.errors import DataError
from hgloc.core.progress import progress
from hgloc.data.prepare.schema import MANIFEST_NAME, load_manifest
from hgloc.data.readers.formats import find_format
from hgloc.data.shards import ShardDataset
from hgloc.refine.cache import cache_path, read_cache, write_cache
from hgloc.refine.features import FeatureExtractor
from hgloc.refine.lifting import lift_keypoints

__all__ = ["NEEDS", "frame_arrays", "open_arrays", "pack", "train_fingerprint"]


def frame_arrays(extractor: FeatureExtractor, image, depth_m, K, edge: float):
    """Return one frame's ``(keypoints (N, 2) float32, descriptors float16, points float32)``.

    Only the keypoints with a 3D point (:func:`~hgloc.refine.lifting.lift_keypoints` of
    ``depth_m`` ``(H, W)`` metres with ``K``) are kept; points are in the colour camera.

    Args:
        extractor: the reference set's feature extractor.
        image: the frame's uint8 RGB image ``(3, H, W)``.
        depth_m: its depth registered to the colour camera, ``(H, W)`` metres, ``0`` = none.
        K: ``(3, 3)`` colour intrinsics at ``(H, W)``.
        edge: largest relative 3x3 depth spread of a kept keypoint
            (:data:`hgloc.refine.lifting.EDGE_TOLERANCE`).
    """
    f = extractor.extract(image)
    points, valid = lift_keypoints(f["keypoints"], depth_m, K, edge)
    return (
        f["keypoints"][valid].numpy(),
        f["descriptors"][valid].numpy().astype(np.float16),
        points[valid].numpy().astype(np.float32),
    )


def pack(frames: list[tuple], seq, frame, D: int) -> dict:
    """Return the cache layout's arrays of :func:`frame_arrays` outputs, in order.

    Args:
        frames: one :func:`frame_arrays` triple per frame, in the reference set's order.
        seq: each frame's sequence number ``(R,)``.
        frame: each frame's number within its sequence ``(R,)``.
        D: the descriptor width (the shape of ``descriptors`` when no frame has any).

    Returns:
        The arrays of :mod:`hgloc.refine.cache`'s layout, ``offsets`` to ``frame``.
    """
    counts = [len(kp) for kp, _, _ in frames]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)

    def cat(k, width, dtype):
        parts = [fr[k] for fr in frames if len(fr[k])]
        return np.concatenate(parts).astype(dtype) if parts else np.zeros((0, width), dtype)

    return {
        "offsets": offsets,
        "keypoints": cat(0, 2, np.float32),
        "descriptors": cat(1, D, np.float16),
        "points": cat(2, 3, np.float32),
        "seq": np.asarray(seq, np.int64),
        "frame": np.asarray(frame, np.int64),
    }


#: What refinement needs, said whenever a scene has neither.
NEEDS = (
    "refinement needs registered depth (7-Scenes, 12-Scenes, synth: prepare --depth) "
    "or a COLMAP model's points3D"
)


def _no_depth(where: str, dataset) -> str:
    """Why a scene without registered depth cannot be refined, by its manifest's ``dataset``."""
    fmt = find_format(dataset)
    if fmt is None or fmt.has_depth:  # its frames have depth: prepare can register it
        return (
            f"{where}: no depth registered to the colour camera (refinement lifts the "
            f"training frames' keypoints with it; {NEEDS}): prepare the scene again with "
            "`hgloc prepare --depth`"
        )
    return (
        f"{where}: the scene ({fmt.title}, dataset {dataset!r}) has no depth and no COLMAP "
        f"model with 3D points; {NEEDS}, so its poses cannot be refined"
    )


def _training_split(data_root, scene: str, pose_source) -> ShardDataset:
    """The training split with depth, or a DataError saying what is missing."""
    manifest = load_manifest(data_root, scene)
    where = f"{data_root}/{scene}/{MANIFEST_NAME}"
    block = manifest.get("depth")
    if not isinstance(block, dict) or block.get("registered") is not True:
        raise DataError(_no_depth(where, manifest.get("dataset")))
    if "train" not in manifest.get("splits", {}):
        raise DataError(f"{where}: no train split, so no reference frames to refine against")
    ds = ShardDataset(data_root, scene, "train", pose_source=pose_source, depth=True)
    if len(ds) == 0:
        raise DataError(f"{where}: the train split has no frames, so nothing to refine against")
    return ds


def _compute(ds: ShardDataset, extractor: FeatureExtractor, edge: float, mode) -> dict:
    K = ds.camera["K"].to(torch.float64)
    frames = []
    for i in progress(
        range(len(ds)), mode=mode, desc=f"{ds.scene} reference features", unit="frame"
    ):
        sample = ds[i]
        frames.append(
            frame_arrays(extractor, sample["image"], sample["depth"][0] / 1000.0, K, edge)
        )
    D = max((fr[1].shape[1] for fr in frames if len(fr[1])), default=128)
    seq, frame = ds.frame_ids()
    return pack(frames, seq, frame, D)


def train_fingerprint(manifest: dict) -> str:
    """Return :func:`hgloc.checkpoint.data_fingerprint` of the manifest's ``train`` split alone.

    The references are the training frames only, so a re-prepared or rewritten test split
    (another fingerprint of the whole scene) leaves their cache valid.

    Args:
        manifest: the prepared scene's parsed manifest, with a ``train`` split.
    """
    return data_fingerprint({**manifest, "splits": {"train": manifest["splits"]["train"]}})


def open_arrays(
    data_root, scene, extractor: FeatureExtractor, pose_source, edge: float, rebuild: bool, mode
):
    """Return ``(training split, cache arrays, cache path, whether they were computed now)``.

    A valid cache (same training data, settings and frames) is read; otherwise the features
    are computed and the cache written, if ``rebuild`` allows replacing a stale one.

    Args:
        data_root: the ``hgloc prepare`` output folder.
        scene: the scene; its training split, with registered depth, is read.
        extractor: the feature extractor (its kind and ``max_keypoints`` name the cache).
        pose_source: the pose set of the split's labels; None: the manifest's first.
        edge: largest relative 3x3 depth spread of a kept keypoint.
        rebuild: recompute and replace a stale cache; False raises for one.
        mode: the ``--progress`` mode of the feature pass.

    Raises:
        DataError: as :meth:`hgloc.refine.references.ReferenceSet.open` says.
    """
    ds = _training_split(data_root, scene, pose_source)
    path = cache_path(data_root, scene, extractor.kind, extractor.max_keypoints)
    fingerprint = train_fingerprint(ds.manifest)
    settings = {
        "features": extractor.kind,
        "detector": extractor.detector,
        "max_keypoints": extractor.max_keypoints,
        "edge": float(edge),
    }
    arrays = read_cache(path, scene, fingerprint, settings) if path.exists() else None
    seq, frame = ds.frame_ids()
    if arrays is not None and not (
        np.array_equal(arrays["seq"], seq) and np.array_equal(arrays["frame"], frame)
    ):
        arrays = None  # the same fingerprint over other frames: never trust it
    if arrays is not None:
        return ds, arrays, path, False
    if path.exists() and not rebuild:
        raise DataError(
            f"{path}: reference feature cache is stale (built from other data or "
            "settings); rebuild it (rebuild=True) or remove it"
        )
    arrays = _compute(ds, extractor, edge, mode)
    write_cache(path, {"scene": scene, "data_fingerprint": fingerprint, **settings}, arrays)
    return ds, arrays, path, True
