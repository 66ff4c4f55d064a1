"""Per-image pose uncertainty by Monte Carlo dropout, as in Bayesian PoseNet.

The method of Kendall & Cipolla, "Modelling uncertainty in deep learning for camera
relocalization", ICRA 2016 (Bayesian PoseNet).

``hgloc localize --samples N`` and ``hgloc eval --samples N`` run each image through ``N``
*thinned* networks: the model in eval mode (BatchNorm uses its running statistics) with its
dropout layers active. The pose reported is the mean of the ``N`` poses and its spread is
the uncertainty:

- **mean pose**: ``t_mean`` the average of the ``N`` translations; ``q_mean`` their chordal
  mean, the unit eigenvector of ``sum_s q_s q_s^T`` with the largest eigenvalue (Markley et
  al. 2007; the same as ``kornia.geometry.quaternion.average_quaternions`` and scipy's
  ``Rotation.mean``, computed here for a whole batch at once), sign ``w >= 0``.
- **translation spread** (metres): ``sqrt(mean_s ||t_s - t_mean||^2)``, the root mean square
  distance of the samples from their mean (the square root of the trace of their covariance,
  normalised by ``N``).
- **rotation spread** (degrees): ``sqrt(mean_s angle(q_s, q_mean)^2)``, the root mean square
  of the angles (:func:`hgloc.geometry.rotation_error_deg`) between each sample and the mean
  rotation.

The passes themselves (masks seeded per sample, one batched forward, bounded memory) are
:mod:`hgloc.inference.dropout`'s; this module judges their spread.

Evaluation of the spread (:func:`uncertainty_summary`): the Spearman rank correlation of
spread and error over the test frames, for translation and rotation, and the
*sparsification curve*: the median error of the most certain ``X%`` of the frames (smallest
spread first), ``X = 10, 20, ..., 100``, beside the oracle curve (frames ordered by their
actual error, the best any uncertainty could do). A useful uncertainty gives a positive
correlation and a curve that falls as frames of large spread are removed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from hgloc.core.options import option

__all__ = [
    "FRACTIONS",
    "MAX_SAMPLES",
    "check_samples",
    "rankdata",
    "samples_option",
    "seed_option",
    "sparsification",
    "spearman",
    "uncertainty_summary",
]

#: Fractions of the frames kept, most certain first, in a sparsification curve.
FRACTIONS = tuple(round(0.1 * k, 1) for k in range(1, 11))
#: Largest ``--samples`` (``hgloc eval`` and ``hgloc localize``).
MAX_SAMPLES = 1000


def rankdata(x) -> np.ndarray:
    """Return the ranks (1..n, ties averaged) of the 1-D array ``x``: scipy's ``rankdata``.

    Args:
        x: the values, any array-like (flattened).
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x), dtype=np.float64)
    ranks[order] = np.arange(1, len(x) + 1)
    values, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    sums = np.zeros(len(values))
    np.add.at(sums, inverse, ranks)
    return (sums / counts)[inverse]


def spearman(x, y) -> float:
    """Return the Spearman rank correlation of ``x`` and ``y`` over the pairs where both are finite.

    The Pearson correlation of their ranks (ties averaged), as ``scipy.stats.spearmanr``;
    NaN with fewer than 3 finite pairs or when either side is constant.

    Args:
        x: the first values ``(N,)`` (array-like or tensor; flattened).
        y: the second values, as many as ``x``.
    """
    x = np.asarray(torch.as_tensor(x).double().cpu(), dtype=np.float64).ravel()
    y = np.asarray(torch.as_tensor(y).double().cpu(), dtype=np.float64).ravel()
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3:
        return math.nan
    rx, ry = rankdata(x[ok]), rankdata(y[ok])
    rx, ry = rx - rx.mean(), ry - ry.mean()
    den = math.sqrt(float((rx * rx).sum() * (ry * ry).sum()))
    return float((rx * ry).sum() / den) if den > 0 else math.nan


def sparsification(error, order_by, fractions: Sequence[float] = FRACTIONS) -> list[float]:
    """Return the median ``error`` of the ``fraction`` of frames with the smallest ``order_by``.

    For each fraction ``f`` the first ``max(1, floor(f * n + 0.5))`` frames in the order of
    ``order_by`` (ascending; NaN counts as the largest) are kept. NaN errors count as ``inf``
    (as in :func:`hgloc.metrics.summarize`). Medians are numpy's (mean of the middle two).

    Args:
        error: the per-frame errors ``(N,)`` (metres or degrees).
        order_by: the per-frame keys ``(N,)`` to keep the smallest of (a spread, or ``error``
            itself for the oracle curve).
        fractions: the fractions of the frames kept, each in ``(0, 1]``.

    Returns:
        One median per fraction; all NaN when there are no frames.
    """
    err = np.asarray(torch.as_tensor(error).double().cpu(), dtype=np.float64).ravel()
    key = np.asarray(torch.as_tensor(order_by).double().cpu(), dtype=np.float64).ravel()
    err = np.where(np.isnan(err), np.inf, err)
    key = np.where(np.isnan(key), np.inf, key)
    order = np.argsort(key, kind="mergesort")
    n = len(err)
    if n == 0:
        return [math.nan for _ in fractions]
    return [float(np.median(err[order[: max(1, math.floor(f * n + 0.5))]])) for f in fractions]


def _finite(v: float) -> float | None:
    """NaN (undefined) as None; inf kept (written as ``Infinity``, as summary medians are)."""
    if v is None or math.isnan(v):
        return None
    return float(v) if math.isinf(v) else round(float(v), 6)


def uncertainty_summary(
    t_err,
    r_err,
    t_spread,
    r_spread,
    *,
    samples: int,
    seed: int,
    fractions: Sequence[float] = FRACTIONS,
) -> dict:
    """Return the ``uncertainty`` block of ``summary.json``: correlations and sparsification.

    Keys: ``method``, ``samples``, ``seed``, ``median_translation_spread_m``,
    ``median_rotation_spread_deg``, ``spearman_translation``, ``spearman_rotation`` (spread
    against error; None when undefined); medians of frames that include an invalid (NaN)
    error are ``inf``, and ``sparsification``: ``fractions``, and for
    ``translation_m`` and ``rotation_deg`` the curve ordered by spread (``by_spread``) and by
    the error itself (``oracle``); ``most_certain_25pct``: the median errors of the quarter of
    the frames with the smallest spread.

    Args:
        t_err: the per-frame translation errors ``(N,)``, metres.
        r_err: the per-frame rotation errors ``(N,)``, degrees.
        t_spread: the per-frame translation spreads ``(N,)``, metres.
        r_spread: the per-frame rotation spreads ``(N,)``, degrees.
        samples: the Monte Carlo dropout passes per image, recorded in the block.
        seed: the seed of the dropout masks, recorded in the block.
        fractions: the fractions of the frames kept in the sparsification curves.
    """
    t_spread_np = np.asarray(torch.as_tensor(t_spread).double(), dtype=np.float64)
    r_spread_np = np.asarray(torch.as_tensor(r_spread).double(), dtype=np.float64)

    def med(v):
        v = v[np.isfinite(v)]
        return float(np.median(v)) if len(v) else math.nan

    curves = {}
    for key, err, spread in (("translation_m", t_err, t_spread), ("rotation_deg", r_err, r_spread)):
        curves[key] = {
            "by_spread": [_finite(v) for v in sparsification(err, spread, fractions)],
            "oracle": [_finite(v) for v in sparsification(err, err, fractions)],
        }
    return {
        "method": "Monte Carlo dropout: mean pose (chordal mean rotation) of the samples; "
        "spread = RMS deviation from it",
        "samples": int(samples),
        "seed": int(seed),
        "median_translation_spread_m": _finite(med(t_spread_np)),
        "median_rotation_spread_deg": _finite(med(r_spread_np)),
        "spearman_translation": _finite(spearman(t_spread, t_err)),
        "spearman_rotation": _finite(spearman(r_spread, r_err)),
        "sparsification": {"fractions": [float(f) for f in fractions], **curves},
        "most_certain_25pct": {
            "translation_m": _finite(sparsification(t_err, t_spread, [0.25])[0]),
            "rotation_deg": _finite(sparsification(r_err, r_spread, [0.25])[0]),
        },
    }


# -- the --samples and --seed options of hgloc eval and hgloc localize -------------------------


def samples_option(effect: str):
    """Return the ``samples`` field of a command's config: its Monte Carlo dropout passes.

    ``effect`` is what the command makes of the passes, set into the shared help text
    ("Monte Carlo dropout: N >= 2 stochastic forward passes per image{effect}; 0 = one
    plain pass"). Check the value with :func:`check_samples`.

    Args:
        effect: what follows "per image" in the help text, its own punctuation and
            leading space included (``"; the pose is their mean ..."``).
    """
    return option(
        0,
        help=f"Monte Carlo dropout: N >= 2 stochastic forward passes per image{effect}; "
        "0 = one plain pass",
    )


def seed_option():
    """Return the ``seed`` field of a command's config: the seed of the dropout masks."""
    return option(0, help="seed of the dropout masks with --samples")


def check_samples(samples) -> None:
    """Check a ``samples`` setting: 0 (one plain pass) or at least 2 passes.

    Args:
        samples: the number of Monte Carlo dropout passes asked for.

    Raises:
        ValueError: ``samples`` is 1, negative, above :data:`MAX_SAMPLES` or not an integer.
    """
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 0 or samples == 1:
        raise ValueError(
            f"samples must be 0 (one plain pass) or at least 2 Monte Carlo dropout passes, got {samples!r}"
        )
    if samples > MAX_SAMPLES:
        raise ValueError(
            f"samples must be at most {MAX_SAMPLES} Monte Carlo dropout passes, got {samples} "
            "(the spread of 1000 passes is already stable to a fraction of a percent)"
        )
