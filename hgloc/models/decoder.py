"""Hourglass decoder: three up-convolutions with skip connections from the encoder (Table 2).

Each layer is the paper's ``Conv-ReLU-BatchNorm`` sequence. The up-convolutions are 4x4,
stride 2, padding 1 transposed convolutions, which exactly double the spatial size:

==========  ===================  ==================  =========================
layer       input (concat)       input (sum, none)   output at a 224 input
==========  ===================  ==================  =========================
UpConv1     stage4: 512          512                 256 x 14 x 14
(fuse)      + stage3 -> 512      256                 (fused with stage3)
UpConv2     512                  256                 128 x 28 x 28
(fuse)      + stage2 -> 256      128                 (fused with stage2)
UpConv3     256                  128                 64 x 56 x 56
(fuse)      + stage1 -> 128      64                  (fused with stage1)
==========  ===================  ==================  =========================

The decoder returns the fused ``56 x 56`` (``H/4 x W/4``) map; the paper's final 3x3 conv
module to 32 channels lives in :class:`hgloc.models.heads.ConvHead`, so that the SPP
ablation (:class:`hgloc.models.heads.SPPHead`) can replace it.

Fusion modes: ``"concat"`` (Hourglass-Pose; the next layer's input widens), ``"sum"``
(HourglassSum-Pose; element-wise), ``"none"`` (no skips, an ablation).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

__all__ = ["FUSIONS", "HourglassDecoder", "conv_relu_bn", "upconv_relu_bn", "xavier_init"]

#: The supported ways to merge an encoder stage into the decoder.
FUSIONS: tuple[str, ...] = ("none", "concat", "sum")


def xavier_init(module: nn.Module) -> None:
    """Xavier-uniform weights and zero biases for every (transposed) conv and linear layer.

    The paper initialises the decoder and regressor "according to Glorot and Bengio".

    Args:
        module: the module whose layers (its own and its submodules') are initialised in place.
    """
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
            nn.init.xavier_uniform_(m.weight)
            if m.bias is not None:
                nn.init.zeros_(m.bias)


def upconv_relu_bn(in_channels: int, out_channels: int) -> nn.Sequential:
    """Return a 4x4 stride-2 transposed conv (doubles H and W), ReLU, BatchNorm.

    Args:
        in_channels: channels of the input map.
        out_channels: channels of the output map (and of the BatchNorm).
    """
    return nn.Sequential(
        nn.ConvTranspose2d(in_channels, out_channels, kernel_size=4, stride=2, padding=1),
        nn.ReLU(inplace=True),
        nn.BatchNorm2d(out_channels),
    )


def conv_relu_bn(in_channels: int, out_channels: int) -> nn.Sequential:
    """Return a 3x3 stride-1 conv (keeps H and W), ReLU, BatchNorm.

    Args:
        in_channels: channels of the input map.
        out_channels: channels of the output map (and of the BatchNorm).
    """
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, kernel_size=3, stride=1, padding=1),
        nn.ReLU(inplace=True),
        nn.BatchNorm2d(out_channels),
    )


class HourglassDecoder(nn.Module):
    """Up-convolutions from stride 32 to stride 4 with skip fusion from the encoder stages.

    Attributes:
        out_channels: channels of the returned map (concat 128, sum and none 64 for ResNet34).
    """

    def __init__(
        self, fusion: str = "concat", stage_channels: Sequence[int] = (64, 128, 256, 512)
    ) -> None:
        """Build the decoder, Xavier-initialised.

        Args:
            fusion: ``"concat"``, ``"sum"`` or ``"none"`` (:data:`FUSIONS`).
            stage_channels: channels of the encoder's four stages (ResNet34: 64, 128, 256, 512).

        Raises:
            ValueError: an unknown ``fusion``.
        """
        super().__init__()
        if fusion not in FUSIONS:
            raise ValueError(f"unknown fusion {fusion!r}; valid: {', '.join(FUSIONS)}")
        c1, c2, c3, c4 = stage_channels
        self.fusion = fusion
        widen = fusion == "concat"
        self.upconv1 = upconv_relu_bn(c4, c3)
        self.upconv2 = upconv_relu_bn(c3 * 2 if widen else c3, c2)
        self.upconv3 = upconv_relu_bn(c2 * 2 if widen else c2, c1)
        self.out_channels = c1 * 2 if widen else c1
        xavier_init(self)

    def _fuse(self, up: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        if up.shape[-2:] != skip.shape[-2:]:
            raise ValueError(
                f"decoder map {tuple(up.shape[-2:])} does not match the encoder stage "
                f"{tuple(skip.shape[-2:])}: input height and width must be multiples of 32"
            )
        if self.fusion == "concat":
            return torch.cat([up, skip], dim=1)
        if self.fusion == "sum":
            return up + skip
        return up

    def forward(self, stages: Sequence[torch.Tensor]) -> torch.Tensor:
        """Return the fused stride-4 map.

        Args:
            stages: the encoder's ``(stage1, stage2, stage3, stage4)``, shapes
                ``(B, 64, H/4, W/4)`` ... ``(B, 512, H/32, W/32)``.

        Returns:
            ``(B, out_channels, H/4, W/4)``.

        Raises:
            ValueError: ``H`` or ``W`` is not a multiple of 32 (the skips cannot align).
        """
        s1, s2, s3, s4 = stages
        x = self._fuse(self.upconv1(s4), s3)
        x = self._fuse(self.upconv2(x), s2)
        return self._fuse(self.upconv3(x), s1)
