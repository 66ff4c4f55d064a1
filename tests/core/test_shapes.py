"""The one shape check used at the geometry and model boundaries."""

from __future__ import annotations

import pytest
import torch

from hgloc.core.shapes import check_shape


@pytest.mark.parametrize(
    ("shape", "spec"),
    [((4,), "*, 4"), ((2, 5, 4), "*, 4"), ((3, 3), "*, 3, 3"), ((2, 3, 8, 9), "B, 3, H, W")],
)
def test_accepts(shape, spec):
    check_shape(torch.zeros(shape), spec, "x")


@pytest.mark.parametrize(
    ("shape", "spec"),
    [
        ((3,), "*, 4"),
        ((4, 3), "*, 4"),
        ((3, 8, 9), "B, 3, H, W"),
        ((2, 1, 8, 9), "B, 3, H, W"),
        ((2, 3, 8, 9, 1), "B, 3, H, W"),
        ((), "*, 4"),
    ],
)
def test_rejects_with_the_name_and_the_shape(shape, spec):
    with pytest.raises(ValueError, match=r"^x must have shape \(.*\), got "):
        check_shape(torch.zeros(shape), spec, "x")


def test_model_and_geometry_use_it():
    from hgloc.geometry import rotation_error_deg
    from hgloc.models import build_model

    with pytest.raises(ValueError, match=r"q1 must have shape \(\*, 4\), got \(3,\)"):
        rotation_error_deg(torch.zeros(3), torch.zeros(4))
    model = build_model(
        "hourglasssum-pose", weights=None, head="spp", hidden=16, input_size=(32, 32)
    )
    with pytest.raises(
        ValueError, match=r"images must have shape \(B, 3, H, W\), got \(3, 32, 32\)"
    ):
        model(torch.zeros(3, 32, 32))
