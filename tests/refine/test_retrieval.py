"""Retrieval scores: what the coarse camera sees, distance and angle, the ranking."""

from __future__ import annotations

import torch

from hgloc.refine.retrieval import distance_scores, frustum_scores, nearest_frames

K = torch.tensor([[50.0, 0.0, 16.0], [0.0, 50.0, 12.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _points(centre, n=16):
    g = torch.Generator().manual_seed(0)
    return torch.tensor(centre, dtype=torch.float64) + 0.1 * torch.randn(
        n, 3, generator=g, dtype=torch.float64
    )


def test_frustum_counts_points_in_front_and_inside_the_image():
    pts = torch.stack(
        [_points([0, 0, 2]), _points([0, 0, -2]), _points([5, 0, 2])]
    )  # ahead, behind, aside
    valid = torch.ones(3, 16, dtype=torch.bool)
    valid[0, 8:] = False
    scores = frustum_scores(torch.eye(4, dtype=torch.float64), pts, valid, K, (24, 32))
    assert scores.tolist() == [1.0, 0.0, 0.0]


def test_frustum_depth_weight_prefers_the_query_scale():
    pts = torch.stack([_points([0, 0, 2]), _points([0, 0, 2])])
    valid = torch.ones(2, 16, dtype=torch.bool)
    depths = torch.stack(
        [torch.full((16,), 2.0), torch.full((16,), 0.5)]
    ).double()  # same scale, close-up
    scores = frustum_scores(torch.eye(4, dtype=torch.float64), pts, valid, K, (24, 32), depths)
    assert scores[0] > 0.9 and 0.2 < scores[1] < 0.3


def test_distance_adds_the_viewing_angle():
    refs = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    refs[1, :3, 3] = torch.tensor([0.3, 0.0, 0.0])
    refs[2, :3, :3] = torch.tensor(
        [[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]], dtype=torch.float64
    )  # 90 deg
    s = distance_scores(torch.eye(4, dtype=torch.float64), refs)
    assert torch.allclose(s, torch.tensor([0.0, -0.3, -0.5 * torch.pi / 2], dtype=torch.float64))


def test_nearest_frames_ranks_breaks_ties_and_cuts_at_the_minimum():
    scores = torch.tensor([0.5, 1.0, 1.0, 0.0])
    tiebreak = torch.tensor([0.0, -2.0, -1.0, 0.0])
    assert nearest_frames(scores, 3, tiebreak) == [2, 1, 0]
    assert nearest_frames(scores, 4, minimum=0.0) == [1, 2, 0]
    assert nearest_frames(torch.tensor([-1.0, -0.5]), 1) == [1]
    assert nearest_frames(torch.zeros(0), 3) == []
