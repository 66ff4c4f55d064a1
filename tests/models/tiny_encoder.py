"""A test-only encoder, registered from tests/: four conv stages, 8-64 channels, ~25k parameters.

The suite's trainings use it through the shared builders (tests/helpers.py), so that a tiny
run's ``last.pt`` is a few hundred KB instead of ResNet34's ~290 MB. ``tests/conftest.py``
imports this module and names it in ``HGLOC_PLUGINS``, so that child processes (``hgloc``
subprocesses, torchrun) know the encoder too. Registering it needs nothing in hgloc/: the
registry's own ``register_encoder``, as any user's encoder would.
"""

from __future__ import annotations

import torch
from torch import nn

from hgloc.models import ENCODERS, register_encoder
from hgloc.models.encoder import load_encoder_state_dict, read_weights_file

#: The name the builders train with.
TINY = "tiny-test"
#: Its stage widths (strides 4, 8, 16, 32).
CHANNELS = (8, 16, 32, 64)


def _stage(cin: int, cout: int, stride: int) -> nn.Sequential:
    k = 4 if stride == 4 else 3
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride=stride, padding=0 if stride == 4 else 1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class TinyEncoder(nn.Module):
    """Four conv-BN-ReLU stages at strides 4, 8, 16, 32 (the encoder contract)."""

    strides = (4, 8, 16, 32)
    out_channels = CHANNELS

    def __init__(self, weights=None, warn: bool = True) -> None:
        super().__init__()
        widths = (3, *CHANNELS)
        strides = (4, 2, 2, 2)
        self.stages = nn.ModuleList(_stage(widths[i], widths[i + 1], strides[i]) for i in range(4))
        if weights == "imagenet":
            raise ValueError("the tiny test encoder has no ImageNet weights")
        if weights is not None:  # random weights are what the tests mean: no warning
            load_encoder_state_dict(self, read_weights_file(weights, TINY), str(weights), TINY)

    def forward(self, image_B3HW: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Return the four maps ``(B, C_i, H/s_i, W/s_i)``."""
        maps, x = [], image_B3HW
        for stage in self.stages:
            x = stage(x)
            maps.append(x)
        return tuple(maps)


if TINY not in ENCODERS:  # imported as a plugin and by the tests: register once
    register_encoder(TINY, "test-only: 4 conv stages, 8-64 channels", CHANNELS)(TinyEncoder)
