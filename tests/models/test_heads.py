"""Heads and regressor: feature sizes of the conv and SPP heads, SPP size invariance."""

from __future__ import annotations

import pytest
import torch

from hgloc.models import build_model, model_from_config
from hgloc.models.heads import ConvHead, PoseRegressor, SPPHead

pytestmark = pytest.mark.filterwarnings("ignore:ResNet34 encoder initialised randomly")


def test_conv_head_features_224(generator):
    head = ConvHead(128, (224, 224))
    assert head.out_features == 32 * 56 * 56 == 100_352
    out = head(torch.randn(2, 128, 56, 56, generator=generator))
    assert out.shape == (2, 100_352)
    with pytest.raises(ValueError, match="input_size"):
        head(torch.randn(2, 128, 64, 64, generator=generator))


def test_conv_head_other_input_size():
    assert ConvHead(64, (256, 320)).out_features == 32 * 64 * 80


@pytest.mark.parametrize(
    ("name", "in_features"), [("hourglass-pose", 100_352), ("hourglasssum-pose", 100_352)]
)
def test_model_fc_input_conv_head_224(name, in_features):
    with torch.device("meta"):  # the 205M-parameter FC without allocating it
        model = model_from_config({"name": name})
    assert model.regressor.fc.in_features == in_features
    assert model.regressor.fc.out_features == 2048


@pytest.mark.parametrize(
    ("fusion", "levels", "in_features"),
    [("concat", (1, 2, 4), 128 * 21), ("sum", (1, 2, 4), 64 * 21), ("none", (1, 3), 64 * 10)],
)
def test_model_fc_input_spp_head(fusion, levels, in_features):
    with torch.device("meta"):
        model = model_from_config(
            {"name": "hourglass-pose", "fusion": fusion, "head": "spp", "spp_levels": levels}
        )
    assert model.regressor.fc.in_features == in_features


def test_spp_output_independent_of_input_size(generator):
    head = SPPHead(64, (1, 2, 4))
    for size in (56, 64, 17):
        assert head(torch.randn(2, 64, size, size, generator=generator)).shape == (2, 64 * 21)


def test_spp_model_accepts_224_and_256(generator):
    torch.manual_seed(0)
    model = build_model("hourglasssum-pose", weights=None, head="spp").eval()
    features = []
    with torch.no_grad():
        for size in (224, 256):
            x = torch.randn(2, 3, size, size, generator=generator)
            fmap = model.decoder(model.encoder(x))
            assert fmap.shape == (2, 64, size // 4, size // 4)
            features.append(model.head(fmap).shape)
            q, t = model(x)
            assert q.shape == (2, 4) and t.shape == (2, 3)
    assert features[0] == features[1] == (2, 1344)


def test_spp_max_pools():
    x = torch.arange(16.0).reshape(1, 1, 4, 4)
    out = SPPHead(1, (1, 2))(x)
    assert out.tolist() == [[15.0, 5.0, 7.0, 13.0, 15.0]]


def test_regressor_shapes_and_layers(generator):
    reg = PoseRegressor(32, hidden=16, dropout=0.5)
    q, t = reg(torch.randn(4, 32, generator=generator))
    assert q.shape == (4, 4) and t.shape == (4, 3)
    assert reg.dropout.p == 0.5 and reg.bn.num_features == 16
    assert torch.count_nonzero(reg.fc.bias) == 0
