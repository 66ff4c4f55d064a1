"""The refinement settings eval, localize and refine share, the refiner they build, its summary.

``hgloc eval --refine``, ``hgloc localize --refine --data DIR`` and ``hgloc refine`` take the
same flags (declared once here): ``--features`` (``sift``: kornia's SIFT, no weights;
``disk``: DISK + LightGlue, weights from the torch hub cache or given files),
``--references K`` (training frames matched per query), ``--max-keypoints`` and
``--min-inliers``. :func:`build_refiner` opens the scene's reference set (the training split
with its registered depth, :meth:`hgloc.refine.ReferenceSet.open`; features cached beside the
shards) and returns the :class:`hgloc.refine.Refiner` that
:class:`hgloc.inference.estimator.PoseEstimator` calls. :func:`refinement_summary` counts what
happened to every pose (kept, or why not) for ``summary.json`` and the printed line.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hgloc.checkpoint import trained_pose_source
from hgloc.core.devices import resolve_device
from hgloc.core.errors import HglocError
from hgloc.core.options import at_least, check_fields, option
from hgloc.refine import FEATURES, REASONS, ReferenceSet, RefineConfig, Refiner

__all__ = [
    "MAX_KEYPOINTS",
    "PrepareFeatures",
    "build_feature_caches",
    "build_refiner",
    "checkpoint_refiner",
    "features_option",
    "max_keypoints_option",
    "min_inliers_option",
    "references_option",
    "refined_record",
    "refinement_summary",
    "settings_refiner",
    "size_problem",
]

_DEFAULTS = RefineConfig()
#: Keypoints per image of a reference set and a query (the measured default, docs/refinement.md).
MAX_KEYPOINTS = 1000


def features_option():
    """The ``features`` field: the local features refinement matches."""
    return option(
        "sift",
        choices=FEATURES,
        help="local features of the refinement: sift (kornia's SIFT, no weights to download) or disk "
        "(kornia's DISK + LightGlue, weights from the torch hub cache)",
    )


def references_option():
    """The ``references`` field: K, the training frames matched against each query."""
    return option(
        _DEFAULTS.references,
        check=at_least(1),
        help="training frames matched against each query by the refinement",
    )


def max_keypoints_option():
    """The ``max_keypoints`` field: keypoints per image, references and queries alike."""
    return option(
        MAX_KEYPOINTS,
        check=at_least(8),
        help="keypoints per image in the refinement, references and queries",
    )


def min_inliers_option():
    """The ``min_inliers`` field: fewest PnP inliers for a refined pose to be kept."""
    return option(
        _DEFAULTS.min_inliers,
        check=at_least(4, "at least 4 (PnP needs 4 points)"),
        help="fewest PnP inliers for a refined pose to be kept; with fewer the coarse pose stays",
    )


@dataclass(frozen=True)
class PrepareFeatures:
    """``hgloc prepare --features``: build the reference feature caches ``--refine`` reads.

    Without it the first ``--refine`` of a scene builds its cache (one pass over the training
    frames); with it ``hgloc prepare`` does, right after the shards (on a CPU node, say, before
    the GPU jobs).
    """

    features: str | None = option(
        None,
        choices=FEATURES,
        help="also build each scene's reference feature cache for --refine now (sift or disk; "
        "needs --depth, or a COLMAP model's points3D); default: the first --refine builds it",
    )
    max_keypoints: int = max_keypoints_option()

    def __post_init__(self):
        """Check the fields (their ``option(check=...)`` and choices).

        Raises:
            ValueError: a field its option refuses.
        """
        check_fields(self)


def build_feature_caches(
    data, scenes: Sequence[str], features: str, max_keypoints: int, *, progress="auto", device="cpu"
) -> list[Path]:
    """Build (or find up to date) the reference feature cache of each scene; return the files.

    The cache :meth:`hgloc.refine.ReferenceSet.open` reads: the same file ``--refine`` would
    write at its first use (its points are in the colour camera, whatever the pose set).

    Args:
        data: the ``hgloc prepare`` output folder.
        scenes: the prepared scenes.
        features: :data:`hgloc.refine.FEATURES` name.
        max_keypoints: keypoints per image (the cache is kept per value).
        progress: a :data:`hgloc.core.progress.PROGRESS_MODES` value for the feature pass.
        device: where the features are computed.

    Raises:
        DataError: a scene without registered depth or a COLMAP model (as
            :meth:`hgloc.refine.ReferenceSet.open`), missing DISK/LightGlue weights.
    """
    return [
        ReferenceSet.open(
            Path(data), scene, features, int(max_keypoints), progress=progress, device=device
        ).cache_path
        for scene in scenes
    ]


def build_refiner(
    data,
    scene: str,
    *,
    pose_source: str | None,
    features: str = "sift",
    references: int = _DEFAULTS.references,
    max_keypoints: int = MAX_KEYPOINTS,
    min_inliers: int = _DEFAULTS.min_inliers,
    progress="auto",
    device="cpu",
) -> Refiner:
    """Return the refiner of ``scene`` of the prepared data ``data``.

    Args:
        data: the ``hgloc prepare`` output folder.
        scene: the scene; its training split (with registered depth) is the map.
        pose_source: the pose set the poses to refine are in (the checkpoint's); None: the
            manifest's first.
        features: :data:`hgloc.refine.FEATURES` name.
        references: K training frames matched per query.
        max_keypoints: keypoints per image.
        min_inliers: fewest PnP inliers for a refined pose to be kept.
        progress: a :data:`hgloc.core.progress.PROGRESS_MODES` value for a first feature pass.
        device: where features are computed and matched (``"cpu"``, ``"cuda"``); PnP-RANSAC
            runs on the CPU (pycolmap).

    Raises:
        DataError: no such scene or pose set, no depth (``hgloc prepare --depth``), a cache
            of another scene, missing DISK/LightGlue weights.
        ValueError: bad settings (``max_keypoints`` under 8, ...).
        HglocError: pycolmap is not installed.
    """
    config = RefineConfig(references=int(references), min_inliers=int(min_inliers))
    if int(max_keypoints) < 8:
        raise ValueError(f"max_keypoints must be at least 8, got {max_keypoints!r}")
    refs = ReferenceSet.open(
        Path(data),
        scene,
        features,
        int(max_keypoints),
        pose_source=pose_source,
        progress=progress,
        device=device,
    )
    return Refiner(refs, config)


def settings_refiner(data, scene: str, pose_source: str | None, settings) -> Refiner:
    """Return :func:`build_refiner` with a command's refinement settings.

    Args:
        data: the ``hgloc prepare`` output folder.
        scene: the scene to refine in.
        pose_source: the pose set the poses are in; None: the manifest's first.
        settings: a command's config with the refinement fields (``features``,
            ``references``, ``max_keypoints``, ``min_inliers``, ``progress``) and its
            ``device`` (``auto`` picks CUDA where there is one).

    Raises:
        DataError, ValueError, HglocError: as :func:`build_refiner`; HglocError also for
            ``device`` ``cuda`` without CUDA.
    """
    return build_refiner(
        data,
        scene,
        pose_source=pose_source,
        features=settings.features,
        references=settings.references,
        max_keypoints=settings.max_keypoints,
        min_inliers=settings.min_inliers,
        progress=settings.progress,
        device=resolve_device(settings.device),
    )


def refinement_summary(results: Sequence, seconds: float | None = None) -> dict:
    """Return what refinement did to every pose: counts by reason, inlier statistics, cost.

    Args:
        results: one :class:`hgloc.refine.RefineResult` per query, ``None`` for a query
            with no network pose (counted as ``"no pose"``).
        seconds: the refinement's wall time (for ``seconds_per_query``), or None.

    Returns:
        ``{"queries", "accepted", "accepted_fraction", "reasons": {reason: count},
        "median_inliers", "median_matches", "seconds_per_query"}``; the medians over the
        queries that reached PnP (NaN-free: None when there are none).
    """
    reasons = {r: 0 for r in REASONS}
    reasons["no pose"] = 0
    inliers, matches = [], []
    for res in results:
        if res is None:
            reasons["no pose"] += 1
            continue
        reasons[res.reason] = reasons.get(res.reason, 0) + 1
        matches.append(res.matches)
        if res.inliers:
            inliers.append(res.inliers)
    n = len(results)
    return {
        "queries": n,
        "accepted": reasons["accepted"],
        "accepted_fraction": reasons["accepted"] / n if n else 0.0,
        "reasons": reasons,
        "median_inliers": float(np.median(inliers)) if inliers else None,
        "median_matches": float(np.median(matches)) if matches else None,
        "seconds_per_query": round(seconds / n, 4) if seconds is not None and n else None,
    }


def checkpoint_refiner(ckpt: dict, checkpoint, data, scene: str | None, settings) -> Refiner:
    """Return the refiner of a checkpoint's poses: its scene (or ``scene``) of ``data``.

    The poses are refined in the pose set the checkpoint was trained on
    (:func:`hgloc.checkpoint.trained_pose_source`).

    Args:
        ckpt: the loaded checkpoint dict (its ``scene``, and its pose set).
        checkpoint: the checkpoint's path, as the message names it.
        data: the ``hgloc prepare`` output folder holding the scene.
        scene: the scene to refine in (``--scene``); None takes the checkpoint's.
        settings: a command's config with the refinement fields and ``device``
            (:func:`settings_refiner`).

    Raises:
        HglocError: ``scene`` is not the checkpoint's (its poses are in that scene's frame).
        DataError, ValueError: as :func:`build_refiner`.
    """
    scene = scene or ckpt["scene"]
    if scene != ckpt["scene"]:
        raise HglocError(
            f"--scene {scene}: {checkpoint} was trained on {ckpt['scene']!r}; its poses are in "
            "that scene's frame and can only be refined against it"
        )
    return settings_refiner(data, scene, trained_pose_source(ckpt), settings)


def size_problem(size, resized, wanted) -> str:
    """Why an image cannot be refined: rescaled, it is not the references' size.

    The message writes sizes as ``WxH``.

    Args:
        size: ``(H, W)`` of the image as read, pixels.
        resized: ``(H, W)`` after rescaling to the checkpoint's ``image_size``.
        wanted: ``(H, W)`` of the reference frames (what their intrinsics are for).
    """
    return (
        f"{size[1]}x{size[0]} rescales to {resized[1]}x{resized[0]}, but the reference frames "
        f"of --refine are {wanted[1]}x{wanted[0]} (the intrinsics are for that size): an image "
        "of another camera or aspect ratio cannot be refined"
    )


def refined_record(est, i: int) -> dict:
    """The ``refined`` block of a localize record: what refinement did, and the network's pose.

    Args:
        est: an :class:`hgloc.inference.estimator.Estimate` with refinement results.
        i: the image's index in it.
    """
    res = est.refined[i]
    return {
        "accepted": bool(res.accepted),
        "reason": res.reason,
        "inliers": int(res.inliers),
        "matches": int(res.matches),
        "q_network": [round(float(v), 7) for v in est.q_network[i]],
        "t_network": [round(float(v), 6) for v in est.t_network[i]],
    }
