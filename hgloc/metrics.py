"""Localization metrics: per-frame errors, summaries, cumulative curves and Table-1 rows.

The paper's Table 1 is in :mod:`hgloc.paper`. Imports only torch, kornia and
numpy.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch

from hgloc.geometry import as_tensor, rotation_error_deg, translation_error

__all__ = [
    "DEFAULT_THRESHOLDS",
    "cumulative_curve",
    "format_result",
    "pose_errors",
    "summarize",
    "threshold_key",
]

#: (metres, degrees) pairs reported as accuracy fractions by :func:`summarize`.
DEFAULT_THRESHOLDS: tuple[tuple[float, float], ...] = ((0.05, 5.0), (0.10, 10.0), (0.25, 10.0))


def pose_errors(
    q_pred: torch.Tensor, t_pred: torch.Tensor, q_true: torch.Tensor, t_true: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Return per-frame ``(translation error m (*,), rotation error deg (*,))``.

    Quaternions are wxyz ``(*, 4)`` (normalised internally, sign-invariant); translations
    ``(*, 3)`` camera centres in metres. Both results have the promoted dtype of the four
    inputs (float16/bfloat16 are computed in float32). A frame whose predicted or true
    quaternion has (near) zero norm gets a NaN rotation error (see :mod:`hgloc.geometry`);
    :func:`summarize` counts such frames as invalid.

    Args:
        q_pred: estimated orientations, wxyz ``(*, 4)``.
        t_pred: estimated camera centres ``(*, 3)``, metres.
        q_true: ground-truth orientations, wxyz ``(*, 4)``.
        t_true: ground-truth camera centres ``(*, 3)``, metres.
    """
    ts = [as_tensor(x) for x in (q_pred, t_pred, q_true, t_true)]
    out = functools.reduce(torch.promote_types, (t.dtype for t in ts))
    q_pred, t_pred, q_true, t_true = (t.to(out) for t in ts)
    return translation_error(t_pred, t_true), rotation_error_deg(q_pred, q_true)


def threshold_key(metres: float, degrees: float) -> str:
    """Return the summary key of an accuracy threshold, e.g. ``"0.05m_5deg"``.

    Args:
        metres: the translation threshold.
        degrees: the rotation threshold.
    """
    return f"{metres:g}m_{degrees:g}deg"


def _errors(x) -> np.ndarray:
    return as_tensor(x).detach().reshape(-1).double().cpu().numpy()


def summarize(
    t_err,
    r_err,
    thresholds: tuple[tuple[float, float], ...] = DEFAULT_THRESHOLDS,
) -> dict:
    """Return summary statistics of per-frame errors.

    Args:
        t_err: translation errors in metres ``(N,)``.
        r_err: rotation errors in degrees ``(N,)``.
        thresholds: ``(metres, degrees)`` pairs; a frame counts as within a threshold when
            both its errors are at most the pair's values.

    Returns:
        A dict with ``frames``, ``invalid_frames``, ``median_translation_m``,
        ``median_rotation_deg``, ``mean_translation_m``, ``mean_rotation_deg`` and
        ``accuracy`` (``{"0.05m_5deg": fraction, ...}``), plain Python ints and floats. The
        median is the usual one (mean of the two middle values for an even count), as numpy
        computes it.

    Invalid frames: a frame is invalid when either of its errors is not finite (NaN, as
    :func:`pose_errors` gives for a zero quaternion, or inf). ``invalid_frames`` counts them.
    Statistics are over all ``frames``, each non-finite error counting as ``+inf`` (an
    infinitely bad prediction): an invalid frame is never within a threshold (fractions keep
    all frames in the denominator), any invalid error makes its mean ``inf``, and its median
    is ``inf`` when at least half of its errors are. So a model that predicts NaN everywhere
    gets accuracy 0 and ``inf`` medians, never a good score. Each median and mean uses its
    own errors: a frame with a NaN rotation but a finite translation error still
    contributes that translation error. ``inf`` is kept as ``float("inf")``; ``json.dumps``
    writes it as ``Infinity`` (which Python's ``json`` reads back, strict JSON parsers do not).
    """
    t = _errors(t_err)
    r = _errors(r_err)
    if t.shape != r.shape:
        raise ValueError(f"t_err and r_err differ in size: {t.shape[0]} vs {r.shape[0]}")
    if t.size == 0:
        raise ValueError("no errors to summarize (empty input)")
    invalid = ~(np.isfinite(t) & np.isfinite(r))
    t = np.where(np.isfinite(t), t, np.inf)
    r = np.where(np.isfinite(r), r, np.inf)
    return {
        "frames": int(t.size),
        "invalid_frames": int(invalid.sum()),
        "median_translation_m": float(np.median(t)),
        "median_rotation_deg": float(np.median(r)),
        "mean_translation_m": float(t.mean()),
        "mean_rotation_deg": float(r.mean()),
        "accuracy": {
            threshold_key(m, d): float(((t <= m) & (r <= d) & ~invalid).mean())
            for m, d in thresholds
        },
    }


def cumulative_curve(errors, max_value: float | None = None, num: int = 200):
    """Return ``(x, fraction)`` numpy arrays: the fraction of frames with error <= x.

    ``x`` is a uniform grid of ``num`` points from 0 to ``max_value`` (default: the largest
    finite error), ready for ``plt.plot(x, fraction)`` as in the paper's Figure 3.
    Non-finite errors (invalid frames) are never <= x but stay in the denominator, so with
    any of them the curve never reaches 1; with only non-finite errors it is 0 on ``[0, 1]``.

    Args:
        errors: per-frame errors ``(N,)`` (metres or degrees); tensor, array or list.
        max_value: the grid's right end; None takes the largest finite error (or 1 when
            there is no positive one).
        num: the number of grid points.

    Raises:
        ValueError: ``errors`` is empty.
    """
    e = _errors(errors)
    if e.size == 0:
        raise ValueError("no errors for a cumulative curve (empty input)")
    finite = np.sort(e[np.isfinite(e)])
    if max_value is not None:
        top = float(max_value)
    else:
        top = float(finite[-1]) if finite.size else 0.0
    x = np.linspace(0.0, top if top > 0 else 1.0, num)
    return x, np.searchsorted(finite, x, side="right") / e.size


def format_result(translation_m: float, rotation_deg: float | None, unit: str = "m") -> str:
    """Return a Table-1 style cell: ``"0.23m, 9.53°"`` (``"0.25m, N/A"`` without rotation).

    ``unit`` names the translation's unit, the prepared scene's manifest ``units``: ``"m"``
    is written right after the number as in the paper; any other (``"model units"`` for an
    unscaled COLMAP model) after a space: ``"0.23 model units, 9.53°"``.

    Args:
        translation_m: the translation error (Table 1's median), in ``unit``; 2 decimals.
        rotation_deg: the rotation error in degrees; None or NaN writes ``N/A``.
        unit: the translation's unit (the manifest's ``units``).
    """
    value = f"{translation_m:.2f}{unit}" if unit == "m" else f"{translation_m:.2f} {unit}"
    if rotation_deg is None or (isinstance(rotation_deg, float) and math.isnan(rotation_deg)):
        return f"{value}, N/A"
    return f"{value}, {rotation_deg:.2f}°"
