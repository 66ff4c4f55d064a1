"""Heads that turn a feature map into a vector, and the pose regressor (Table 2).

- :class:`ConvHead` -- the paper's final conv module (3x3 conv to 32 channels,
  Conv-ReLU-BN, stride 1) flattened: ``32 * (H/4) * (W/4)`` features, 100,352 at 224x224.
  The regressor's first FC layer on it has ~205.5M parameters.
- :class:`SPPHead` -- spatial pyramid pooling (He et al. 2014) *instead of* the conv module
  (the paper's ablation): adaptive max pooling of the decoder's fused map (128 channels with
  concat fusion, 64 with sum or none) to ``l x l`` bins for each level ``l``; a fixed
  ``channels * sum(l^2)`` vector whatever the input size (2,688 / 1,344 for levels 1, 2, 4).
- :class:`GlobalPoolHead` -- global average pooling of the last encoder stage (512), the
  PoseNet-style ``resnet34-pose`` baseline.
- :class:`PoseRegressor` -- FC(hidden) + BatchNorm1d + ReLU + dropout, then FC_q (4) and
  FC_t (3).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from hgloc.models.decoder import conv_relu_bn, xavier_init
from hgloc.paper import CROP_SIZE, DROPOUT, HIDDEN

__all__ = ["HEADS", "ConvHead", "GlobalPoolHead", "PoseRegressor", "SPPHead"]

#: Heads that can follow the hourglass decoder.
HEADS: tuple[str, ...] = ("conv", "spp")


class ConvHead(nn.Module):
    """The final conv module (to ``channels``) at stride 4, flattened.

    Attributes:
        out_features: ``channels * (H/4) * (W/4)``.
    """

    def __init__(
        self,
        in_channels: int,
        input_size: Sequence[int] = (CROP_SIZE, CROP_SIZE),
        channels: int = 32,
    ) -> None:
        """Build the head, Xavier-initialised.

        Args:
            in_channels: channels of the decoder's map.
            input_size: ``(H, W)`` of the images the model takes, pixels; fixes the FC input
                size (the paper's 224x224 crops by default).
            channels: output channels of the conv module (the paper: 32).
        """
        super().__init__()
        h, w = input_size
        self.map_size = (h // 4, w // 4)
        self.conv = conv_relu_bn(in_channels, channels)
        self.out_features = channels * self.map_size[0] * self.map_size[1]
        xavier_init(self)

    def forward(self, x_BCHW: torch.Tensor) -> torch.Tensor:
        """Return ``(B, out_features)`` from the decoder's map ``(B, C, H/4, W/4)``.

        Args:
            x_BCHW: the decoder's map, ``C = in_channels``, of the size the head was built for.

        Raises:
            ValueError: the map's size is not that of the ``input_size`` built for.
        """
        if tuple(x_BCHW.shape[-2:]) != self.map_size:
            raise ValueError(
                f"the conv head was built for {self.map_size[0] * 4}x{self.map_size[1] * 4} "
                f"inputs (decoder map {self.map_size}) but got a {tuple(x_BCHW.shape[-2:])} map; "
                f"build the model with input_size=(H, W) or use head='spp'"
            )
        return torch.flatten(self.conv(x_BCHW), 1)


class SPPHead(nn.Module):
    """Spatial pyramid pooling: adaptive max pooling to ``l x l`` bins per level, concatenated.

    Attributes:
        out_features: ``in_channels * sum(l * l for l in levels)``, independent of ``H, W``.
    """

    def __init__(self, in_channels: int, levels: Sequence[int] = (1, 2, 4)) -> None:
        """Build the head (it has no weights).

        Args:
            in_channels: channels of the pooled map.
            levels: bins per side at each pyramid level, default ``(1, 2, 4)``.
        """
        super().__init__()
        self.levels = tuple(int(level) for level in levels)
        self.out_features = in_channels * sum(level * level for level in self.levels)

    def forward(self, x_BCHW: torch.Tensor) -> torch.Tensor:
        """Return ``(B, out_features)`` for a map ``(B, C, H, W)`` of any size.

        Args:
            x_BCHW: the map to pool, ``C = in_channels``.
        """
        pooled = [torch.flatten(F.adaptive_max_pool2d(x_BCHW, lv), 1) for lv in self.levels]
        return torch.cat(pooled, dim=1)


class GlobalPoolHead(nn.Module):
    """Global average pooling: ``(B, C, H, W) -> (B, C)``.

    Attributes:
        out_features: ``in_channels``.
    """

    def __init__(self, in_channels: int) -> None:
        """Build the head (it has no weights).

        Args:
            in_channels: channels of the pooled map (the last encoder stage: 512).
        """
        super().__init__()
        self.out_features = in_channels

    def forward(self, x_BCHW: torch.Tensor) -> torch.Tensor:
        """Return the spatial mean ``(B, C)``.

        Args:
            x_BCHW: the map to pool, ``(B, C, H, W)``.
        """
        return x_BCHW.mean(dim=(-2, -1))


class PoseRegressor(nn.Module):
    """FC(hidden) + BatchNorm1d + ReLU + dropout, then FC_q (4) and FC_t (3), Xavier-initialised."""

    def __init__(self, in_features: int, hidden: int = HIDDEN, dropout: float = DROPOUT) -> None:
        """Build the regressor, Xavier-initialised.

        Args:
            in_features: size of the head's vector (its ``out_features``).
            hidden: width of the localization layer (the paper: 2048).
            dropout: dropout probability after it (the paper: 0.5).
        """
        super().__init__()
        self.fc = nn.Linear(in_features, hidden)
        self.bn = nn.BatchNorm1d(hidden)
        self.relu = nn.ReLU(inplace=True)
        self.dropout = nn.Dropout(dropout)
        self.fc_q = nn.Linear(hidden, 4)
        self.fc_t = nn.Linear(hidden, 3)
        xavier_init(self)

    def forward(self, x_BF: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return the raw ``(q (B, 4), t (B, 3))`` for features ``(B, in_features)``.

        In training mode BatchNorm1d needs ``B > 1``. Under autocast the output layers
        FC_q and FC_t run in float32 (autocast disabled, their input cast up), so the pose
        is never rounded to bf16: ~1 cm on a 4 m translation, ~0.4 deg on q.

        Args:
            x_BF: the head's vectors ``(B, in_features)``.
        """
        h = self.dropout(self.relu(self.bn(self.fc(x_BF))))
        with torch.autocast(h.device.type, enabled=False):
            h = h.float()
            return self.fc_q(h), self.fc_t(h)
