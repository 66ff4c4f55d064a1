"""Hourglass decoder: per-fusion shapes, Conv-ReLU-BN order, alignment errors."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from hgloc.models.decoder import FUSIONS, HourglassDecoder

STAGES_224 = [(64, 56), (128, 28), (256, 14), (512, 7)]


def _stages(generator, size_ratio: int = 1, batch: int = 2) -> list[torch.Tensor]:
    return [
        torch.randn(batch, c, s * size_ratio, s * size_ratio, generator=generator)
        for c, s in STAGES_224
    ]


@pytest.mark.parametrize(
    ("fusion", "widths", "out_channels"),
    [("concat", (512, 512, 256), 128), ("sum", (512, 256, 128), 64), ("none", (512, 256, 128), 64)],
)
def test_shapes_224(fusion, widths, out_channels, generator):
    dec = HourglassDecoder(fusion)
    assert [
        dec.upconv1[0].in_channels,
        dec.upconv2[0].in_channels,
        dec.upconv3[0].in_channels,
    ] == list(widths)
    assert dec.out_channels == out_channels
    out = dec(_stages(generator))
    assert out.shape == (2, out_channels, 56, 56)


def test_upconv_intermediate_sizes(generator):
    dec = HourglassDecoder("sum")
    s1, s2, s3, s4 = _stages(generator)
    assert dec.upconv1(s4).shape == (2, 256, 14, 14)
    assert dec.upconv2(s3).shape == (2, 128, 28, 28)
    assert dec.upconv3(s2).shape == (2, 64, 56, 56)


def test_sum_uses_skips_and_none_ignores_them(generator):
    stages = _stages(generator)
    zeroed = [torch.zeros_like(s) for s in stages[:3]] + [stages[3]]
    for fusion, changes in (("sum", True), ("none", False)):
        dec = HourglassDecoder(fusion).eval()
        with torch.no_grad():
            differs = not torch.allclose(dec(stages), dec(zeroed))
        assert differs == changes


def test_conv_relu_bn_order_and_xavier():
    dec = HourglassDecoder("concat")
    layer = dec.upconv1
    assert [type(m) for m in layer] == [nn.ConvTranspose2d, nn.ReLU, nn.BatchNorm2d]
    conv = layer[0]
    assert conv.kernel_size == (4, 4) and conv.stride == (2, 2) and conv.padding == (1, 1)
    assert torch.count_nonzero(conv.bias) == 0


def test_misaligned_input_errors(generator):
    dec = HourglassDecoder("concat")
    stages = _stages(generator)
    stages[2] = stages[2][..., :13, :13]
    with pytest.raises(ValueError, match="multiples of 32"):
        dec(stages)


def test_unknown_fusion():
    with pytest.raises(ValueError, match=", ".join(FUSIONS)):
        HourglassDecoder("max")
