"""RefineConfig's checks and RefineResult's defaults."""

from __future__ import annotations

import pytest
import torch

from hgloc.refine.config import REASONS, RefineConfig, RefineResult


@pytest.mark.parametrize(
    "bad",
    [
        dict(references=0),
        dict(retrieval="random"),
        dict(ratio=0.0),
        dict(ratio=1.5),
        dict(min_inliers=3),
        dict(max_move_m=0.0),
        dict(max_move_deg=-1.0),
        dict(max_error_px=0),
    ],
)
def test_bad_settings_are_refused_naming_them(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        RefineConfig(**bad)


def test_result_without_pnp_has_no_move_and_no_inliers():
    res = RefineResult(
        q=torch.tensor([1.0, 0, 0, 0]), t=torch.zeros(3), accepted=False, reason="no reference"
    )
    assert res.inliers == 0 and res.matches == 0 and res.references == []
    assert res.moved_m != res.moved_m  # NaN
    assert res.reason in REASONS and REASONS[0] == "accepted"
