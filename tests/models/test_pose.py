"""PoseModel: encoder, optional decoder, head and regressor; (q, t) per image."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from hgloc.models.heads import PoseRegressor
from hgloc.models.pose import PoseModel


class Stages(nn.Module):
    """Four 'stage maps': the image pooled to 8, 4, 2, 1 pixels (channels 3)."""

    def forward(self, x):
        return [nn.functional.adaptive_avg_pool2d(x, s) for s in (8, 4, 2, 1)]


class Flat(nn.Module):
    out_features = 3

    def forward(self, fmap):
        self.seen = tuple(fmap.shape)
        return fmap.mean(dim=(2, 3))


class FirstStage(nn.Module):
    def forward(self, stages):
        return stages[0]


def model(decoder=None) -> PoseModel:
    torch.manual_seed(0)
    return PoseModel(Stages(), decoder, Flat(), PoseRegressor(3, hidden=8, dropout=0.0))


def test_without_a_decoder_the_head_sees_the_last_stage():
    m = model()
    q, t = m.train()(torch.randn(4, 3, 16, 16))
    assert m.head.seen == (4, 3, 1, 1)
    assert q.shape == (4, 4) and t.shape == (4, 3)
    assert m.config == {}


def test_the_decoder_merges_the_stages():
    m = model(FirstStage())
    m.eval()(torch.randn(2, 3, 16, 16))
    assert m.head.seen == (2, 3, 8, 8)


def test_eval_mode_gives_canonical_unit_quaternions():
    m = model()
    with torch.no_grad():
        m.regressor.fc_q.bias.copy_(torch.tensor([-5.0, 1.0, 0.0, 0.0]))
    x = torch.randn(3, 3, 16, 16)
    q_raw, _ = m.train()(x)
    m.eval()
    q, t = m(x)
    assert torch.allclose(q.norm(dim=-1), torch.ones(3), atol=1e-6)
    assert (q[:, 0] >= 0).all()
    assert q.dtype == torch.float32 and t.dtype == torch.float32
    # the raw training output is not normalised
    assert not torch.allclose(q_raw.norm(dim=-1), torch.ones(3), atol=1e-3)


def test_eval_mode_same_rotation_as_raw_output():
    m = model().eval()
    x = torch.randn(2, 3, 16, 16)
    q, _ = m(x)
    m.regressor.train(False)
    raw, _ = m.regressor(m.head(m.encoder(x)[-1]))
    unit = raw / raw.norm(dim=-1, keepdim=True)
    unit = torch.where(unit[:, :1] < 0, -unit, unit)
    assert torch.allclose(q, unit, atol=1e-6)


def test_zero_quaternion_is_nan_not_an_error():
    m = model().eval()
    with torch.no_grad():
        m.regressor.fc_q.weight.zero_()
        m.regressor.fc_q.bias.zero_()
    q, t = m(torch.randn(2, 3, 16, 16))
    assert torch.isnan(q).all()
    assert torch.isfinite(t).all()


def test_rejects_a_bad_shape():
    with pytest.raises(
        ValueError, match=r"images must have shape \(B, 3, H, W\), got \(3, 16, 16\)"
    ):
        model().eval()(torch.randn(3, 16, 16))


def test_rejects_integer_images():
    with pytest.raises(ValueError, match=r"images must be float \(normalised\), got torch.uint8"):
        model().eval()(torch.zeros(2, 3, 16, 16, dtype=torch.uint8))


def test_channels_last_input_gives_the_same_pose():
    m = model().eval()
    x = torch.randn(2, 3, 16, 16)
    q1, t1 = m(x)
    q2, t2 = m(x.to(memory_format=torch.channels_last))
    assert torch.allclose(q1, q2, atol=1e-6) and torch.allclose(t1, t2, atol=1e-6)
