"""The pose network: encoder, optional decoder, head and regressor, an image batch to (q, t).

Assembled from presets by :mod:`hgloc.models.registry`; independent of how it was named.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from hgloc.core.shapes import check_shape
from hgloc.geometry import canonical_quaternion
from hgloc.models.heads import PoseRegressor

__all__ = ["PoseModel"]


class PoseModel(nn.Module):
    """Encoder, optional decoder, head and regressor: an image batch to a camera pose.

    Attributes:
        config: the JSON-able dict the registry built it from (set by
            :func:`hgloc.models.build_model`).
    """

    def __init__(
        self,
        encoder: nn.Module,
        decoder: nn.Module | None,
        head: nn.Module,
        regressor: PoseRegressor,
    ) -> None:
        """Assemble the network from its parts; ``config`` starts empty.

        Args:
            encoder: returns the four stage maps (an encoder of :mod:`hgloc.models.encoders`).
            decoder: merges the stages into one map; ``None`` uses the last stage
                (``resnet34-pose``).
            head: turns the map into a vector with an ``out_features`` attribute.
            regressor: :class:`~hgloc.models.heads.PoseRegressor`.
        """
        super().__init__()
        self.encoder = encoder
        self.decoder = decoder
        self.head = head
        self.regressor = regressor
        self.config: dict[str, Any] = {}

    def forward(self, image_B3HW: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return the camera pose ``(q, t)`` (camera-to-world) for each image.

        Args:
            image_B3HW: float images ``(B, 3, H, W)`` normalised with the scene statistics;
                contiguous or ``torch.channels_last``.

        Returns:
            ``q (B, 4)`` as ``(w, x, y, z)``: raw (unnormalised) in training mode, unit norm with
            ``w >= 0`` in eval mode; ``t (B, 3)`` the camera centre in metres.
        """
        check_shape(image_B3HW, "B, 3, H, W", "images")
        if not image_B3HW.is_floating_point():
            raise ValueError(f"images must be float (normalised), got {image_B3HW.dtype}")
        stages = self.encoder(image_B3HW)
        fmap = stages[-1] if self.decoder is None else self.decoder(stages)
        q, t = self.regressor(self.head(fmap))  # float32 even under autocast
        if not self.training:
            with torch.autocast(q.device.type, enabled=False):
                q = canonical_quaternion(q, invalid="nan")
        return q, t
