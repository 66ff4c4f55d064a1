"""hgloc.evaluation.uncertainty: Monte Carlo dropout mechanics, the mean pose and spread, and their statistics."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from hgloc.errors import HglocError
from hgloc.evaluation import uncertainty
from hgloc.evaluation.uncertainty import (
    MAX_SAMPLES,
    check_samples,
    chordal_mean,
    mc_dropout_forward,
    mc_dropout_pose,
    sparsification,
    spearman,
    summarize_samples,
    uncertainty_summary,
)
from tests.helpers import REPO


def _model(dropout: float = 0.5):
    from hgloc.models import build_model

    torch.manual_seed(0)
    return build_model(
        "hourglasssum-pose", weights=None, head="spp", hidden=32, dropout=dropout,
        input_size=(32, 32),
    ).eval()  # fmt: skip


@pytest.fixture(scope="module")
def model():
    return _model()


@pytest.fixture(scope="module")
def images():
    return torch.randn(3, 3, 32, 32, generator=torch.Generator().manual_seed(1))


def test_shapes_and_eval_mode_kept(model, images):
    q, t = mc_dropout_forward(model, images, 5)
    assert q.shape == (5, 3, 4) and t.shape == (5, 3, 3)
    assert not model.training  # left as it was
    model.train()
    try:
        mc_dropout_forward(model, images, 2)
        assert model.training
    finally:
        model.eval()
    m = mc_dropout_pose(model, images, 5)
    assert m["q"].shape == (3, 4) and m["t"].shape == (3, 3)
    assert m["t_spread_m"].shape == (3,) and m["r_spread_deg"].shape == (3,)
    assert bool((m["q"][:, 0] >= 0).all()) and torch.allclose(m["q"].norm(dim=-1), torch.ones(3))


def test_batched_forward_equals_separate_passes(model, images):
    """One forward of N x B equals N forwards of B, pass k with the masks of sample k."""
    q, t = mc_dropout_forward(model, images, 6, seed=3)
    for k in range(6):
        qk, tk = mc_dropout_forward(model, images, 1, seed=3, first_sample=k)
        assert torch.allclose(qk[0], q[k], atol=1e-5) and torch.allclose(tk[0], t[k], atol=1e-5)
    # Sharing the layers before the first dropout gives the numbers of repeated images.
    qi, ti = mc_dropout_forward(model, images, 6, seed=3, share="input")
    qf, tf = mc_dropout_forward(model, images, 6, seed=3, share="features")
    assert torch.allclose(qi, qf, atol=1e-5) and torch.allclose(ti, tf, atol=1e-5)
    assert torch.allclose(q, qf)


def test_samples_differ_and_do_not_depend_on_the_batch(model, images):
    q, t = mc_dropout_forward(model, images, 4)
    assert not torch.allclose(t[0], t[1])  # the dropout is active
    q1, t1 = mc_dropout_forward(model, images[1:2], 4)
    assert torch.allclose(t1[:, 0], t[:, 1], atol=1e-5) and torch.allclose(
        q1[:, 0], q[:, 1], atol=1e-5
    )
    # Same seed, same numbers; another seed, other masks.
    assert torch.equal(mc_dropout_forward(model, images, 4)[1], t)
    assert not torch.allclose(mc_dropout_forward(model, images, 4, seed=1)[1], t)


def test_mask_statistics():
    """Feature-wise: each kept feature is x / (1 - p); about p of them are zero."""
    from hgloc.evaluation.uncertainty import _sampling

    net = torch.nn.Sequential(torch.nn.Identity(), torch.nn.Dropout(0.3))
    x = torch.ones(2, 4000)
    with torch.no_grad(), _sampling(net, list(range(5)), 0, expand=True):
        y = net(x).view(5, 2, 4000)
    assert torch.equal(y[:, 0], y[:, 1])  # one mask per sample, the same for every image
    kept = y != 0
    assert abs(1 - float(kept.float().mean()) - 0.3) < 0.02
    assert torch.allclose(y[kept], torch.full_like(y[kept], 1 / 0.7))


def test_spread_is_zero_without_dropout(images):
    m = mc_dropout_pose(_model(dropout=0.0), images, 5)
    assert float(m["t_spread_m"].abs().max()) == 0.0
    assert float(m["r_spread_deg"].abs().max()) < 1e-3  # float32 angles of identical samples


def test_model_without_dropout_is_refused(images):
    model = _model()
    model.regressor.dropout = torch.nn.Identity()
    with pytest.raises(HglocError, match="no dropout layer"):
        mc_dropout_forward(model, images, 3)
    with pytest.raises(ValueError, match="samples"):
        mc_dropout_forward(_model(), images, 0)


def test_chordal_mean_matches_kornia():
    from kornia.geometry.quaternion import Quaternion, average_quaternions

    g = torch.Generator().manual_seed(0)
    base = torch.nn.functional.normalize(
        torch.randn(4, 4, generator=g, dtype=torch.float64), dim=-1
    )
    q = base[None] + 0.1 * torch.randn(7, 4, 4, generator=g, dtype=torch.float64)
    q[::2] = -q[::2]  # signs must not matter
    mean = chordal_mean(q)
    for b in range(4):
        ref = average_quaternions(Quaternion(q[:, b])).data[0]
        ref = -ref if ref[0] < 0 else ref
        assert torch.allclose(mean[b], ref, atol=1e-9)
    q[3, 1] = float("nan")
    assert bool(torch.isnan(chordal_mean(q)[1]).all()) and bool(
        torch.isfinite(chordal_mean(q)[0]).all()
    )


def test_summarize_samples_spreads():
    from hgloc.geometry import rotation_error_deg

    s = math.sqrt(0.5)
    # Translations +-0.1 m along x around (1, 2, 3): RMS distance 0.1 m.
    t = torch.tensor([[[1.1, 2.0, 3.0]], [[0.9, 2.0, 3.0]]])
    # Rotations of +-10 degrees about z around 90 degrees about z: RMS angle 10 degrees.
    a, b = math.radians(50), math.radians(40)
    q = torch.tensor([[[math.cos(a), 0, 0, math.sin(a)]], [[math.cos(b), 0, 0, math.sin(b)]]])
    m = summarize_samples(q, t)
    assert torch.allclose(m["t"], torch.tensor([[1.0, 2.0, 3.0]]))
    assert abs(float(m["t_spread_m"][0]) - 0.1) < 1e-6
    assert abs(float(m["r_spread_deg"][0]) - 10.0) < 1e-3
    assert float(rotation_error_deg(m["q"][0], torch.tensor([s, 0, 0, s]))) < 1e-3
    one = summarize_samples(q[:1], t[:1])
    assert float(one["t_spread_m"][0]) == 0.0


def test_spearman_matches_scipy():
    stats = pytest.importorskip("scipy.stats")
    g = np.random.default_rng(0)
    x = g.normal(size=200)
    y = x + g.normal(size=200)
    assert abs(spearman(x, y) - stats.spearmanr(x, y).statistic) < 1e-12
    xt, yt = np.round(x, 1), np.round(y, 0)  # many ties
    assert abs(spearman(xt, yt) - stats.spearmanr(xt, yt).statistic) < 1e-12
    xn = x.copy()
    xn[:5] = np.nan  # non-finite pairs are left out
    ok = np.isfinite(xn)
    assert abs(spearman(xn, y) - stats.spearmanr(xn[ok], y[ok]).statistic) < 1e-12
    assert math.isnan(spearman([1.0, 1.0, 1.0], [1.0, 2.0, 3.0]))
    assert math.isnan(spearman([1.0, 2.0], [1.0, 2.0]))


def test_sparsification_and_summary():
    err = torch.tensor([1.0, 2.0, 3.0, 4.0, 100.0, float("nan"), 5.0, 6.0, 7.0, 8.0])
    spread = torch.tensor([0.1, 0.2, 0.3, 0.4, 9.0, 0.05, 0.5, 0.6, 0.7, 0.8])
    curve = sparsification(err, spread, [0.1, 0.2, 0.5, 1.0])
    assert curve[0] == math.inf  # the NaN error (most certain here) counts as infinitely bad
    assert curve[1] == math.inf  # median of (inf, 1)
    assert curve[2] == 3.0 and curve[3] == 5.5
    oracle = sparsification(err, err, [0.1, 1.0])
    assert oracle == [1.0, 5.5]
    s = uncertainty_summary(err, err, spread, spread, samples=5, seed=0)
    assert s["samples"] == 5 and len(s["sparsification"]["fractions"]) == 10
    assert s["sparsification"]["translation_m"]["by_spread"][-1] == 5.5
    assert s["sparsification"]["translation_m"]["by_spread"][0] == math.inf
    assert s["spearman_translation"] == 1.0  # NaN errors are left out of the correlation
    assert s["most_certain_25pct"]["translation_m"] == sparsification(err, spread, [0.3])[0]


_MEASURE = (
    "import resource, subprocess, sys\n"
    "subprocess.run([sys.executable, '-m', 'hgloc', *sys.argv[1:]], check=True)\n"
    "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
)


def _peak_rss_mb(args: list[str]) -> float:
    """The peak RSS (MB) of ``python -m hgloc ARGS``: RUSAGE_CHILDREN of a fresh parent."""
    done = subprocess.run([sys.executable, "-c", _MEASURE, *args], check=True, cwd=REPO,
                          capture_output=True, text=True)  # fmt: skip
    return int(done.stdout.split()[-1]) / 1024


def test_eval_memory_does_not_grow_with_samples(tiny_data, tiny_run, tmp_path):
    """Peak RSS of ``eval --samples 1000`` stays within 100 MB of ``--samples 10`` (chunks)."""
    data, scene = tiny_data
    base = ["eval", "--checkpoint", str(tiny_run / "final.pt"), "--data", str(data),
            "--scene", scene, "--device", "cpu", "--progress", "off"]  # fmt: skip
    small = _peak_rss_mb([*base, "--out", str(tmp_path / "s10"), "--samples", "10"])
    large = _peak_rss_mb([*base, "--out", str(tmp_path / "s1000"), "--samples", str(MAX_SAMPLES)])
    print(f"peak RSS: --samples 10 {small:.0f} MB, --samples {MAX_SAMPLES} {large:.0f} MB")
    assert large - small < 100, (small, large)


def test_chunked_samples_equal_one_pass(model, images, monkeypatch):
    whole = mc_dropout_forward(model, images, 7, seed=4)
    monkeypatch.setattr(uncertainty, "CHUNK_ROWS", 6)  # 2 samples of 3 images per pass
    q, t = mc_dropout_forward(model, images, 7, seed=4)
    assert torch.allclose(q, whole[0], atol=1e-6) and torch.allclose(t, whole[1], atol=1e-6)
    with pytest.raises(ValueError, match=f"at most {MAX_SAMPLES}"):
        check_samples(MAX_SAMPLES + 1)
