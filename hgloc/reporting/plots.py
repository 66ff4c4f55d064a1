"""Every plot hgloc shows: ``hgloc eval``'s, the recipes' and the demo's.

The tables are in :mod:`hgloc.reporting.tables`.

Plots (PNG files, written atomically by :func:`hgloc.reporting.png.save_png`):

- :func:`cdf_plot` (``cdf.png``, the paper's Figure 3) and :func:`hist_plot` (``hist.png``,
  Figure 4);
- :func:`trajectory_plot` (``trajectory.png``): true camera paths and predicted centres;
- :func:`errors_over_time_plot` (``errors_over_time.png``): errors against frame index;
- :func:`uncertainty_plot` (``uncertainty.png``): spread against error and sparsification;
- :func:`bar_plot`: median errors per variant and scene (the recipes' ``<name>.png``);
- :func:`eval_plots`: all of an evaluation's plots, with the warnings for non-finite frames.

Files hgloc may replace: every plot is recorded in its folder's record of what hgloc wrote
(:func:`hgloc.reporting.png.save_png`, :mod:`hgloc.core.ownership`), and a PNG that record does not
list unchanged is never replaced, whatever its ``Software`` chunk says.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from hgloc import __version__
from hgloc.core.ownership import write_recorded
from hgloc.metrics import cumulative_curve, format_result
from hgloc.reporting.png import save_png

__all__ = [
    "bar_plot",
    "cdf_plot",
    "errors_over_time_plot",
    "eval_plots",
    "hist_plot",
    "recall_curves_plot",
    "trajectory_plot",
    "uncertainty_plot",
    "view_axes",
]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _np(x) -> np.ndarray:
    return np.asarray(torch.as_tensor(x).double().cpu(), dtype=np.float64)


# -- evaluation plots ------------------------------------------------------------------------


def cdf_plot(path, label: str, t_err, r_err) -> Path:
    """Write the cumulative error curves (the paper's Figure 3) of finite errors to ``path``.

    Args:
        path: the PNG file (``cdf.png``); returned.
        label: the curves' legend entry (the model and scene).
        t_err: the per-frame translation errors ``(N,)``, metres.
        r_err: the per-frame rotation errors ``(N,)``, degrees.
    """
    plt = _pyplot()
    specs = [
        ("translation error (m)", torch.as_tensor(t_err)),
        ("rotation error (deg)", torch.as_tensor(r_err)),
    ]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, (xlabel, err) in zip(axes, specs):
        x, frac = cumulative_curve(err, num=300)
        ax.plot(x, frac * 100, label=label)
        ax.set(xlabel=xlabel, ylabel="frames (%)", ylim=(0, 100), xlim=(0, x[-1]))
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    fig.suptitle("cumulative error")
    fig.tight_layout()
    return save_png(fig, path)


def hist_plot(path, label: str, t_err, r_err) -> Path:
    """Write error histograms (the paper's Figure 4) of finite errors to ``path``.

    Args:
        path: the PNG file (``hist.png``); returned.
        label: what the title names (the model and scene).
        t_err: the per-frame translation errors ``(N,)``, metres.
        r_err: the per-frame rotation errors ``(N,)``, degrees.
    """
    plt = _pyplot()
    specs = [("rotation error (deg)", _np(r_err)), ("translation error (m)", _np(t_err))]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, (xlabel, err) in zip(axes, specs):
        ax.hist(err, bins=40, color="tab:blue", alpha=0.8)
        ax.set(xlabel=xlabel, ylabel="frames")
        ax.grid(alpha=0.3)
    fig.suptitle(f"error histograms: {label}")
    fig.tight_layout()
    return save_png(fig, path)


_AXES = "xyz"


def view_axes(t_true) -> tuple[tuple[int, int], tuple[int, int]]:
    """Return the world axes of the two views: ``((a, b), (a, c))``.

    ``a, b`` are the two axes along which the true camera centres spread most (standard
    deviation), ``c`` the remaining one: the first view looks along ``c`` (a top view for a
    hand-held camera whose height changes least), the second along ``b``.

    Args:
        t_true: the true camera centres ``(N, 3)`` (any shape ending in 3).

    Returns:
        Axis indices (0, 1, 2 for x, y, z) of the two views' horizontal and vertical axes.
    """
    spread = _np(t_true).reshape(-1, 3).std(0)
    order = [int(i) for i in np.argsort(-spread, kind="mergesort")]
    return (order[0], order[1]), (order[0], order[2])


def trajectory_plot(path, label: str, seq, t_true, t_pred, t_err) -> Path:
    """Write ``trajectory.png``: true camera paths and predicted centres, two views.

    Each sequence's true camera centres are a line (frames in order); each prediction is a
    point coloured by its translation error (colour bar in metres) joined to its true centre
    by a short grey segment. The views are the plane of the two axes of largest spread and
    the plane of the largest and the smallest (:func:`view_axes`), with equal aspect, in
    metres. Frames whose prediction is not finite must be left out by the caller.

    Args:
        path: the PNG file; returned.
        label: what the title names (the model and scene).
        seq: each frame's sequence number ``(N,)``.
        t_true: the true camera centres ``(N, 3)``, metres (world frame).
        t_pred: the predicted camera centres ``(N, 3)``, metres.
        t_err: the translation errors ``(N,)``, metres (the points' colours).
    """
    from matplotlib.collections import LineCollection

    plt = _pyplot()
    seq, tt, tp, err = _np(seq).astype(int), _np(t_true), _np(t_pred), _np(t_err)
    views = view_axes(tt)
    fig, axes = plt.subplots(1, 2, figsize=(9.6, 4.4))
    vmax = float(np.percentile(err, 98)) if len(err) else 1.0
    vmax = vmax if vmax > 0 else 1.0
    points = None
    for ax, (i, j) in zip(axes, views):
        segments = np.stack([tt[:, [i, j]], tp[:, [i, j]]], axis=1)
        ax.add_collection(
            LineCollection(segments, colors="0.6", linewidths=0.6, alpha=0.7, zorder=1)
        )
        for k, s in enumerate(sorted(set(seq.tolist()))):
            m = seq == s
            ax.plot(
                tt[m, i],
                tt[m, j],
                "-",
                color=f"C{k % 10}",
                lw=1.6,
                zorder=2,
                label=f"seq-{s:02d} true path",
            )
        points = ax.scatter(
            tp[:, i],
            tp[:, j],
            c=err,
            cmap="viridis",
            vmin=0,
            vmax=vmax,
            s=10,
            zorder=3,
            edgecolors="none",
        )
        ax.set_xlabel(f"world {_AXES[i]} (m)")
        ax.set_ylabel(f"world {_AXES[j]} (m)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.autoscale_view()
        ax.grid(alpha=0.3)
    axes[0].set_title(f"plane of largest spread ({_AXES[views[0][0]]}, {_AXES[views[0][1]]})")
    axes[1].set_title(f"side view ({_AXES[views[1][0]]}, {_AXES[views[1][1]]})")
    axes[0].legend(fontsize=8, loc="best")
    if points is not None:
        bar = fig.colorbar(points, ax=list(axes), shrink=0.85, pad=0.02)
        bar.set_label("translation error (m)" + (", capped at 98th pct." if len(err) > 50 else ""))
    fig.suptitle(f"{label}: true camera paths (lines), predicted centres (points)", fontsize=11)
    return save_png(fig, path)


def errors_over_time_plot(path, label: str, seq, frame, t_err, r_err) -> Path:
    """Write ``errors_over_time.png``: translation and rotation error against frame index.

    One panel per sequence: translation error (m, left axis) and rotation error (degrees,
    right axis), each sequence's medians as dashed lines. Non-finite errors are left out by
    the caller.

    Args:
        path: the PNG file; returned.
        label: what the title names (the model and scene).
        seq: each frame's sequence number ``(N,)``.
        frame: each frame's index in its sequence ``(N,)`` (the x axis).
        t_err: the per-frame translation errors ``(N,)``, metres.
        r_err: the per-frame rotation errors ``(N,)``, degrees.
    """
    plt = _pyplot()
    seq, frame, te, re_ = _np(seq).astype(int), _np(frame).astype(int), _np(t_err), _np(r_err)
    seqs = sorted(set(seq.tolist()))
    fig, axes = plt.subplots(len(seqs), 1, figsize=(10, 2.6 * len(seqs) + 0.6), squeeze=False)
    for ax, s in zip(axes[:, 0], seqs):
        m = seq == s
        order = np.argsort(frame[m], kind="mergesort")
        f, a, b = frame[m][order], te[m][order], re_[m][order]
        ax.plot(f, a, color="tab:blue", lw=1.0, label="translation")
        ax.axhline(np.median(a), color="tab:blue", ls="--", lw=1.0)
        ax.set_ylabel("translation error (m)", color="tab:blue")
        ax.set_ylim(bottom=0)
        ax2 = ax.twinx()
        ax2.plot(f, b, color="tab:orange", lw=1.0, label="rotation")
        ax2.axhline(np.median(b), color="tab:orange", ls="--", lw=1.0)
        ax2.set_ylabel("rotation error (deg)", color="tab:orange")
        ax2.set_ylim(bottom=0)
        ax.set_title(
            f"seq-{s:02d}: median {format_result(float(np.median(a)), float(np.median(b)))} (dashed)",
            fontsize=10,
        )
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("frame index")
    fig.suptitle(f"errors over time: {label}")
    fig.tight_layout()
    return save_png(fig, path)


def uncertainty_plot(
    path, label: str, t_err, r_err, *, t_spread, r_spread, uncertainty: dict
) -> Path:
    """Write ``uncertainty.png``: spread against error, and the sparsification curves.

    ``t_spread``, ``r_spread`` are the frames' spreads and ``uncertainty`` the block of
    :func:`hgloc.evaluation.uncertainty.uncertainty_summary` (its Spearman correlations and curves).

    Top: each frame's spread against its error (log axes), with the Spearman correlation.
    Bottom: median error of the most certain X% of frames (ordered by spread), beside the
    oracle ordering by the error itself and the median of all frames.

    Args:
        path: the PNG file; returned.
        label: what the title names (the model and scene).
        t_err: the per-frame translation errors ``(N,)``, metres.
        r_err: the per-frame rotation errors ``(N,)``, degrees.
        t_spread: the per-frame translation spreads ``(N,)``, metres.
        r_spread: the per-frame rotation spreads ``(N,)``, degrees.
        uncertainty: :func:`hgloc.evaluation.uncertainty.uncertainty_summary`'s block.
    """
    plt = _pyplot()
    curve = uncertainty["sparsification"]
    x = np.asarray(curve["fractions"]) * 100
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.2))
    specs = [
        (
            "translation",
            "m",
            _np(t_err),
            _np(t_spread),
            curve["translation_m"],
            uncertainty["spearman_translation"],
        ),
        (
            "rotation",
            "deg",
            _np(r_err),
            _np(r_spread),
            curve["rotation_deg"],
            uncertainty["spearman_rotation"],
        ),
    ]
    for col, (name, unit, err, spread, c, rho) in enumerate(specs):
        ax = axes[0, col]
        ok = np.isfinite(err) & np.isfinite(spread) & (err > 0) & (spread > 0)
        ax.scatter(spread[ok], err[ok], s=8, alpha=0.6, edgecolors="none")
        if ok.any():
            ax.set_xscale("log")
            ax.set_yscale("log")
        ax.set(xlabel=f"{name} spread ({unit})", ylabel=f"{name} error ({unit})")
        ax.set_title(f"Spearman {'n/a' if rho is None else f'{rho:.2f}'}", fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax = axes[1, col]
        ax.plot(
            x, [np.nan if v is None else v for v in c["by_spread"]], "o-", label="ordered by spread"
        )
        ax.plot(
            x,
            [np.nan if v is None else v for v in c["oracle"]],
            "--",
            color="0.5",
            label="oracle (by error)",
        )
        ax.axhline(
            np.nan if c["by_spread"][-1] is None else c["by_spread"][-1], color="0.7", lw=0.8
        )
        ax.set(
            xlabel="most certain frames kept (%)",
            ylabel=f"median {name} error ({unit})",
            xlim=(0, 102),
        )
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Monte Carlo dropout, {uncertainty['samples']} samples: {label}")
    fig.tight_layout()
    return save_png(fig, path)


def eval_plots(
    out, label: str, pred: dict, t_err, r_err, uncertainty: dict | None = None
) -> list[Path]:
    """Write an evaluation's plots into ``out``; return the files written.

    ``cdf.png``, ``hist.png`` and ``errors_over_time.png`` use the frames with finite errors,
    ``trajectory.png`` those with a finite predicted position, ``uncertainty.png`` (with
    ``uncertainty``, and ``pred`` holding ``t_spread_m``/``r_spread_deg``) those with finite
    errors and spreads. Left-out frames are counted in a warning; a plot with no frame left
    is not drawn (a warning says so).

    Args:
        out: the output folder.
        label: what the titles name (the model and scene).
        pred: :func:`hgloc.evaluation.predict.predict`'s dict (``seq``, ``frame``, ``t_pred``,
            ``t_true``, and the spreads for ``uncertainty.png``).
        t_err: the per-frame translation errors ``(N,)``, metres.
        r_err: the per-frame rotation errors ``(N,)``, degrees.
        uncertainty: the summary's ``uncertainty`` block, or None (no ``uncertainty.png``).
    """
    out = Path(out)
    t_err, r_err = torch.as_tensor(t_err), torch.as_tensor(r_err)
    written: list[Path] = []
    finite = torch.isfinite(t_err) & torch.isfinite(r_err)
    plots = "cdf.png, hist.png and errors_over_time.png"
    none = f"no frame has finite errors (the model predicts NaN or inf?): {plots} are not drawn"
    if _frames_kept(out, finite, none=none, some=f"with non-finite errors are left out of {plots}"):
        te, re_ = t_err[finite], r_err[finite]
        written.append(cdf_plot(out / "cdf.png", label, te, re_))
        written.append(hist_plot(out / "hist.png", label, te, re_))
        written.append(
            errors_over_time_plot(
                out / "errors_over_time.png",
                label,
                pred["seq"][finite],
                pred["frame"][finite],
                te,
                re_,
            )
        )
    pos = torch.isfinite(pred["t_pred"]).all(-1) & torch.isfinite(t_err)
    none = "no finite predicted position: trajectory.png is not drawn"
    if _frames_kept(
        out, pos, none=none, some="with a non-finite prediction are left out of trajectory.png"
    ):
        written.append(
            trajectory_plot(
                out / "trajectory.png",
                label,
                pred["seq"][pos],
                pred["t_true"][pos],
                pred["t_pred"][pos],
                t_err[pos],
            )
        )
    if uncertainty is not None:
        written.append(
            uncertainty_plot(
                out / "uncertainty.png",
                label,
                t_err,
                r_err,
                t_spread=pred["t_spread_m"],
                r_spread=pred["r_spread_deg"],
                uncertainty=uncertainty,
            )
        )
    return written


def _frames_kept(out, mask, *, none: str, some: str) -> bool:
    """Warn of the frames ``mask`` leaves out of a plot; return whether any frame is kept.

    The warning (attributed to :func:`eval_plots`' caller) is ``OUT: none`` when no frame
    is kept, else ``OUT: K of N frame(s) some`` when some are left out.
    """
    if not bool(mask.any()):
        warnings.warn(f"{out}: {none}", stacklevel=3)
        return False
    if not bool(mask.all()):
        warnings.warn(f"{out}: {int((~mask).sum())} of {len(mask)} frame(s) {some}", stacklevel=3)
    return True


# -- recipes -----------------------------------------------------------------------------


def bar_plot(path, title: str, summaries: Sequence[dict]) -> Path:
    """Write the median errors per variant (bars) and scene (groups) to ``path`` (a PNG).

    Args:
        path: the PNG file; returned.
        title: the figure's title.
        summaries: one per variant and scene, with ``variant``, ``scene`` and the median
            errors (a missing pair is no bar).
    """
    plt = _pyplot()
    scenes = list(dict.fromkeys(s["scene"] for s in summaries))
    variants = list(dict.fromkeys(s["variant"] for s in summaries))
    by = {(s["scene"], s["variant"]): s for s in summaries}
    fig, axes = plt.subplots(1, 2, figsize=(max(6, 1.6 * len(scenes) + 3), 3.6))
    width = 0.8 / max(1, len(variants))
    for ax, key, label in zip(
        axes,
        ("median_translation_m", "median_rotation_deg"),
        ("median translation (m)", "median rotation (deg)"),
    ):
        for i, v in enumerate(variants):
            vals = [by[(sc, v)][key] if (sc, v) in by else math.nan for sc in scenes]
            ax.bar(np.arange(len(scenes)) + i * width, vals, width, label=v)
        ax.set_xticks(np.arange(len(scenes)) + 0.4 - width / 2, scenes, rotation=30)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return save_png(fig, path)


def recall_curves_plot(path, curves: dict, *, xlabel: str, max_value: float = 30.0) -> Path:
    """Write one cumulative curve per method (``{label: errors}``, inf = failure) to ``path``.

    The y axis is the fraction of all frames (failures included) with an error at most x.
    ``path`` ending in ``.pdf`` (any case) is written as a PDF (``Creator: hgloc ...``),
    recorded in its folder's record of hgloc's outputs (:mod:`hgloc.core.ownership`); any other path
    as a PNG (:func:`hgloc.reporting.png.save_png`).

    Args:
        path: the PNG or PDF file; returned.
        curves: ``{label: errors}``, one curve per method (``inf``: a failed frame).
        xlabel: the x axis' label (the error and its unit).
        max_value: the x axis' end, in the errors' unit.
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    xs = np.linspace(0.0, max_value, 301)
    for label, errors in curves.items():
        err = np.asarray(errors, dtype=np.float64)
        frac = (err[None, :] <= xs[:, None]).mean(axis=1) if err.size else np.zeros_like(xs)
        ax.plot(xs, frac * 100, label=label)
    ax.set(xlabel=xlabel, ylabel="frames (%)", ylim=(0, 100), xlim=(0, max_value))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    fig.tight_layout()
    if Path(path).suffix.lower() != ".pdf":
        return save_png(fig, path)
    meta = {"Creator": f"hgloc {__version__}"}
    try:
        return write_recorded(
            path,
            lambda p: fig.savefig(p, format="pdf", metadata=meta),
            what="a plot written by hgloc",
        )
    finally:
        plt.close(fig)
