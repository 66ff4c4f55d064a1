"""hgloc.inference.dropout: Monte Carlo dropout mechanics, the mean pose and its spread."""

from __future__ import annotations

import math

import pytest
import torch

from hgloc.core.errors import HglocError
from hgloc.evaluation.uncertainty import MAX_SAMPLES, check_samples
from hgloc.inference import dropout
from hgloc.inference.dropout import (
    chordal_mean,
    mc_dropout_forward,
    mc_dropout_pose,
    summarize_samples,
)
from tests.helpers import dropout_model

_model = dropout_model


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
    from hgloc.inference.dropout import _sampling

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


def test_chunked_samples_equal_one_pass(model, images, monkeypatch):
    whole = mc_dropout_forward(model, images, 7, seed=4)
    monkeypatch.setattr(dropout, "CHUNK_ROWS", 6)  # 2 samples of 3 images per pass
    q, t = mc_dropout_forward(model, images, 7, seed=4)
    assert torch.allclose(q, whole[0], atol=1e-6) and torch.allclose(t, whole[1], atol=1e-6)
    with pytest.raises(ValueError, match=f"at most {MAX_SAMPLES}"):
        check_samples(MAX_SAMPLES + 1)
