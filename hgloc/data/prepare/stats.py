"""Statistics of a prepared scene: exact image mean/std, and a default beta from its poses."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["FALLBACK_BETA", "default_beta_from_poses", "image_stats", "pixel_sums"]

#: The beta of :func:`default_beta_from_poses` when the training poses have no spread to
#: measure (hgloc.training.train's default for scenes without a value of their own).
FALLBACK_BETA = 3.0

_LEVELS = np.arange(256, dtype=np.int64)


def pixel_sums(hwc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return per-channel ``(sum x, sum x^2)`` int64 of a uint8 ``(H, W, 3)`` image (exact).

    Args:
        hwc: a uint8 RGB image ``(H, W, 3)``, values 0..255.

    Returns:
        ``(sum, sumsq)``, each int64 ``(3,)``: the sums of the pixel values and of their
        squares, per channel, on the 0..255 scale.
    """
    flat = hwc.reshape(-1, 3)
    hist = np.stack([np.bincount(flat[:, c], minlength=256) for c in range(3)])
    return hist @ _LEVELS, hist @ (_LEVELS * _LEVELS)


def image_stats(shards: Iterable[dict]) -> tuple[list[float], list[float]]:
    """Return per-channel mean and std on the 0..1 scale from exact integer pixel sums.

    ``std`` is the population standard deviation.

    Args:
        shards: one summary per shard, each with ``sum`` and ``sumsq`` (3 ints: the
            per-channel sums of :func:`pixel_sums`, 0..255 scale) and ``count`` (pixels per
            channel); at least one pixel in all.

    Returns:
        ``(mean, std)``, each a list of 3 floats (RGB) on the 0..1 scale.
    """
    s, ss, n = [0, 0, 0], [0, 0, 0], 0
    for info in shards:
        s = [a + b for a, b in zip(s, info["sum"])]
        ss = [a + b for a, b in zip(ss, info["sumsq"])]
        n += info["count"]
    mean = [v / n / 255 for v in s]
    var = [max(v2 * n - v * v, 0) / (n * n) for v, v2 in zip(s, ss)]  # exact in Python ints
    return mean, [float(np.sqrt(v)) / 255 for v in var]


def _mean_quaternion(q: np.ndarray) -> np.ndarray:
    """Return the average of unit quaternions ``(N, 4)`` (Markley et al. 2007), ``w >= 0``.

    The eigenvector of ``sum q q^T`` with the largest eigenvalue: sign-invariant, the same
    average as kornia's ``average_quaternions`` that the mean-pose baseline uses.
    """
    _, vecs = np.linalg.eigh(q.T @ q)
    mean = vecs[:, -1]
    return -mean if mean[0] < 0 else mean


def default_beta_from_poses(q, t) -> float:
    """Return a default beta for a scene from the spread of its training poses.

    The paper's loss is ``||t - t^|| + beta ||q - q^||``. For data without a tuned value,
    beta makes the two terms equally large for the mean-pose predictor, i.e. it is the
    ratio of the training set's typical translation and quaternion distances to its mean
    pose::

        beta = median_i ||t_i - t_mean|| / median_i min(||q_i - q_mean||, ||q_i + q_mean||)

    with ``t_mean`` the centroid and ``q_mean`` the quaternion average (Markley). The result
    is rounded to two significant digits. On 7-Scenes-sized rooms this gives 1 to 5, the
    range of the paper's values; it scales with the scene (tens to hundreds for Cambridge's
    street scenes, in metres) and with the units of a COLMAP model, as beta must.
    :data:`FALLBACK_BETA` is returned when either spread is zero (a single pose, a camera
    that only turns or only moves) or not finite.

    Args:
        q: ``(N, 4)`` quaternions wxyz (normalised here).
        t: ``(N, 3)`` translations (camera centres).

    Raises:
        ValueError: shapes other than ``(N, 4)`` and ``(N, 3)`` with the same ``N >= 1``.
    """
    q = np.asarray(q, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 4 or t.shape != (len(q), 3) or len(q) == 0:
        raise ValueError(f"expected q (N, 4) and t (N, 3) with N >= 1, got {q.shape} and {t.shape}")
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    if not np.isfinite(q).all() or not np.isfinite(t).all() or (norm == 0).any():
        return FALLBACK_BETA
    q = q / norm
    q_mean = _mean_quaternion(q)
    d_t = float(np.median(np.linalg.norm(t - t.mean(axis=0), axis=1)))
    d_q = np.minimum(np.linalg.norm(q - q_mean, axis=1), np.linalg.norm(q + q_mean, axis=1))
    d_q = float(np.median(d_q))
    if not (d_t > 0 and d_q > 1e-9 and np.isfinite(d_t / d_q)):
        return FALLBACK_BETA
    return float(f"{d_t / d_q:.2g}")
