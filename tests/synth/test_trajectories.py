"""hgloc.synth.trajectories: smooth camera paths inside the room."""

from __future__ import annotations

import numpy as np
import torch

from hgloc.synth import (
    ROOM_BOUNDS,
    trajectory,
)
from tests import helpers

_surface_distance = helpers.surface_distance


def test_trajectory_is_smooth_and_inside_the_room():
    for seq in (1, 2, 3):
        T = trajectory(seq, 200, seed=5).numpy()
        assert T.shape == (200, 4, 4) and T.dtype == np.float64
        R, c = T[:, :3, :3], T[:, :3, 3]
        np.testing.assert_allclose(
            R.transpose(0, 2, 1) @ R, np.broadcast_to(np.eye(3), R.shape), atol=1e-9
        )
        np.testing.assert_allclose(np.linalg.det(R), 1, atol=1e-9)
        assert (np.linalg.norm(np.diff(c, axis=0), axis=-1) < 0.1).all()
        cos = np.einsum("nij,nij->n", R[1:], R[:-1])  # trace of the relative rotation
        assert np.degrees(np.arccos(np.clip((cos - 1) / 2, -1, 1))).max() < 10
        assert np.min([ROOM_BOUNDS[1] - c, c - ROOM_BOUNDS[0]]) > 0.4
        assert _surface_distance(c).min() > 0.3  # clear of the objects too
        to_centre = np.array([0.0, 0.0, 1.0]) - c
        assert (np.einsum("ni,ni->n", R[:, :, 2], to_centre) > 0).all()  # facing inwards
    np.testing.assert_array_equal(trajectory(1, 10, 3), trajectory(1, 10, 3))
    assert not torch.equal(trajectory(1, 10, 3), trajectory(2, 10, 3))
    assert not torch.equal(trajectory(1, 10, 3), trajectory(1, 10, 4))
    assert trajectory(1, 1, 0).shape == (1, 4, 4)
