"""hgloc.reporting.plots: tables, plots, and the files it may replace."""

from __future__ import annotations

import warnings

import pytest
import torch

from hgloc.reporting import plots, tables
from hgloc.reporting.png import is_our_png
from tests import helpers

PNG = b"\x89PNG\r\n\x1a\n"


_summary = helpers.summary_record


def _pred(n=40, seqs=(3, 5)):
    g = torch.Generator().manual_seed(0)
    k = torch.arange(n, dtype=torch.float64)
    t_true = torch.stack([torch.cos(k / 6) * 2, torch.sin(k / 6), 0.1 * torch.sin(k / 3)], -1)
    t_pred = t_true + 0.1 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    seq = torch.tensor([seqs[int(i) * len(seqs) // n] for i in range(n)])
    return {
        "seq": seq,
        "frame": torch.arange(n) % (n // len(seqs)),
        "t_true": t_true,
        "t_pred": t_pred,
        "q_pred": torch.tensor([[1.0, 0, 0, 0]]).expand(n, 4),
    }


def test_view_axes_take_the_largest_spread():
    t = torch.tensor([[0.0, 5.0, 0.1], [0.0, -5.0, -0.1], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    assert plots.view_axes(t) == ((1, 0), (1, 2))


def test_eval_plots_write_pngs_and_skip_non_finite(tmp_path):
    pred = _pred()
    t_err = (pred["t_pred"] - pred["t_true"]).norm(dim=-1)
    r_err = t_err * 30
    pred["t_pred"][4] = float("nan")
    t_err[4] = float("nan")
    r_err[7] = float("inf")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        written = plots.eval_plots(tmp_path, "model (room)", pred, t_err, r_err)
    names = sorted(p.name for p in written)
    assert names == ["cdf.png", "errors_over_time.png", "hist.png", "trajectory.png"]
    for p in written:
        assert p.read_bytes()[:8] == PNG and is_our_png(p)
    text = " ".join(str(w.message) for w in caught)
    assert "2 of 40 frame(s) with non-finite errors" in text
    assert "1 of 40 frame(s) with a non-finite prediction" in text


def test_eval_plots_with_nothing_finite_warns(tmp_path):
    pred = _pred(n=4, seqs=(1,))
    nan = torch.full((4,), float("nan"))
    pred["t_pred"][:] = float("nan")
    with pytest.warns(UserWarning, match="not drawn"):
        assert plots.eval_plots(tmp_path, "x", pred, nan, nan) == []


def test_uncertainty_plot(tmp_path):
    from hgloc.evaluation.uncertainty import uncertainty_summary

    g = torch.Generator().manual_seed(0)
    spread = torch.rand(50, generator=g) + 0.01
    err = spread * (1 + torch.rand(50, generator=g))
    u = uncertainty_summary(err, err * 10, spread, spread * 10, samples=8, seed=0)
    path = plots.uncertainty_plot(
        tmp_path / "u.png", "x", err, err * 10, t_spread=spread, r_spread=spread * 10, uncertainty=u
    )
    assert path.read_bytes()[:8] == PNG


def test_bar_plot_via_experiments(tmp_path):
    from hgloc.experiments.recipe import write_report

    summaries = [_summary(variant="a"), _summary(scene="fire", variant="b")]
    md, png = write_report(tmp_path, "t", "Title", summaries)
    text = md.read_text()
    assert text.startswith("# Title\n\n" + tables.VARIANTS_HEADER)
    assert "| fire | b |" in text and png.read_bytes()[:8] == PNG
