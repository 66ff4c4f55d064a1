"""default_beta_from_poses: the documented rule on hand-computed poses, and its fallbacks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hgloc.data.prepare.stats import FALLBACK_BETA, default_beta_from_poses


def _about_z(deg: float) -> list[float]:
    h = math.radians(deg) / 2
    return [math.cos(h), 0.0, 0.0, math.sin(h)]


def test_hand_computed_beta():
    # Centres 1 m either side of their mean; orientations 60 degrees either side of theirs:
    # ||q - q_mean|| = 2 sin(60 deg / 4) = 0.5176, so beta = 1 / 0.5176 = 1.93 -> 1.9.
    q = np.array([_about_z(60), _about_z(-60)])
    t = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    assert default_beta_from_poses(q, t) == 1.9
    assert default_beta_from_poses(q, 10 * t) == 19.0  # scales with the units
    assert default_beta_from_poses(-q, t) == 1.9  # sign-invariant
    assert default_beta_from_poses(np.array([_about_z(60), _about_z(-60)]) * 3, t) == 1.9


def test_fallback_without_spread():
    q = np.array([_about_z(10), _about_z(10)])
    t = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    assert default_beta_from_poses(q, t) == FALLBACK_BETA  # a camera that only moves
    assert default_beta_from_poses(q[:1], t[:1]) == FALLBACK_BETA  # one pose
    assert default_beta_from_poses(np.zeros((2, 4)), t) == FALLBACK_BETA
    with pytest.raises(ValueError, match=r"q \(N, 4\) and t \(N, 3\)"):
        default_beta_from_poses(q, t[:, :2])


def test_format_result_prints_the_manifest_units():
    from hgloc.metrics import format_result

    assert format_result(0.23, 9.53) == "0.23m, 9.53°"
    assert format_result(0.23, 9.53, unit="m") == "0.23m, 9.53°"
    assert format_result(1.5, 2.0, unit="model units") == "1.50 model units, 2.00°"
    assert format_result(1.5, None, unit="model units") == "1.50 model units, N/A"
