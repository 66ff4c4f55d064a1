"""Which training frames a coarse pose should be matched against.

Two scores, both from the coarse pose only (no image):

- :func:`frustum_scores` (``retrieval="frustum"``): the share of a reference frame's lifted
  3D points (a fixed sample per frame, :class:`~hgloc.refine.references.ReferenceSet`)
  that fall inside the coarse query camera's image, in front of it, each weighted by how
  alike its depth is in both cameras. It counts overlap of what is seen, so a frame a metre
  away looking at the same wall beats one beside the query looking elsewhere.
- :func:`distance_scores` (``retrieval="distance"``): camera centre distance plus
  :data:`METRES_PER_RADIAN` times the angle between the optical axes, negated (higher is
  nearer).

:meth:`hgloc.refine.refiner.Refiner.retrieve` takes as candidates the frames with a positive
frustum score (some of their points in the coarse view) and ranks them by either.

Cameras are ``world_from_color`` ``(4, 4)`` matrices (the colour camera, OpenCV axes), in the
labels' world frame.
"""

from __future__ import annotations

import torch
from kornia.geometry.camera import project_points
from kornia.geometry.linalg import inverse_transformation, transform_points

__all__ = ["METRES_PER_RADIAN", "distance_scores", "frustum_scores", "nearest_frames"]

#: Weight of the viewing angle in :func:`distance_scores`: one radian counts as this many metres.
METRES_PER_RADIAN = 0.5


def frustum_scores(
    world_from_query: torch.Tensor,
    points: torch.Tensor,
    valid: torch.Tensor,
    K: torch.Tensor,
    size: tuple[int, int],
    depths: torch.Tensor | None = None,
) -> torch.Tensor:
    """Return ``(R,)`` float64: how much of each reference's lifted points the query camera sees.

    A point counts when it projects inside the query image in front of the camera; with
    ``depths`` (its ``z`` in the reference camera) it counts ``min(z_ref / z_query,
    z_query / z_ref)``, so a reference seeing the same surface at another scale (a close-up
    of a patch, whose every point the query sees) scores below one at the query's scale.

    Args:
        world_from_query: ``(4, 4)`` coarse pose of the query's colour camera.
        points: ``(R, S, 3)`` world points sampled from each reference's lifted keypoints.
        valid: ``(R, S)`` bool, which of ``points`` exist.
        K: ``(3, 3)`` the query's intrinsics at ``size``.
        size: ``(H, W)`` of the query image, pixels.
        depths: ``(R, S)`` the points' depths in their reference camera, or None.
    """
    R, S, _ = points.shape
    query_from_world = inverse_transformation(world_from_query.to(torch.float64)[None])
    cam = transform_points(query_from_world, points.to(torch.float64).reshape(1, -1, 3))[0]
    z = cam[:, 2]
    uv = project_points(cam, K.to(torch.float64)[None].expand(len(cam), 3, 3))
    H, W = size
    inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= W - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= H - 0.5)
    seen = ((z > 1e-3) & inside).reshape(R, S) & valid
    weight = seen.to(torch.float64)
    if depths is not None:
        zq, zr = z.reshape(R, S).clamp(min=1e-3), depths.to(torch.float64).clamp(min=1e-3)
        weight = weight * torch.minimum(zr / zq, zq / zr)
    return weight.sum(1) / valid.sum(1).clamp(min=1).to(torch.float64)


def distance_scores(world_from_query: torch.Tensor, world_from_refs: torch.Tensor) -> torch.Tensor:
    """Return ``(R,)`` float64: minus (centre distance + :data:`METRES_PER_RADIAN` x axis angle).

    Args:
        world_from_query: ``(4, 4)`` coarse pose of the query's colour camera.
        world_from_refs: ``(R, 4, 4)`` the references' colour cameras (``world_from_color``).
    """
    q, refs = world_from_query.to(torch.float64), world_from_refs.to(torch.float64)
    dist = (refs[:, :3, 3] - q[:3, 3]).norm(dim=1)
    cos = (refs[:, :3, 2] * q[:3, 2]).sum(1).clamp(-1.0, 1.0)
    return -(dist + METRES_PER_RADIAN * torch.arccos(cos))


def nearest_frames(
    scores: torch.Tensor, k: int, tiebreak: torch.Tensor | None = None, minimum: float | None = None
) -> list[int]:
    """Return the indices of the ``k`` best ``scores`` (highest first), each above ``minimum``.

    ``tiebreak`` ``(R,)`` (higher wins) orders equal scores; ``frustum`` scores tie often
    (whole frames inside the view), so the refiner passes :func:`distance_scores`. With
    ``minimum`` (the refiner's ``0`` for frustum scores: frames that see nothing of the
    query's view) no frame scoring at or below it is returned.

    Args:
        scores: ``(R,)`` one score per frame, higher is better.
        k: the most indices returned.
        tiebreak: ``(R,)`` a second score ordering equal ``scores`` (higher wins), or None.
        minimum: frames scoring at or below it are left out; None keeps every one.
    """
    if len(scores) == 0:
        return []
    key = scores.to(torch.float64)
    if tiebreak is not None:  # scale the tiebreak below the smallest score step
        t = tiebreak.to(torch.float64)
        span = (t.max() - t.min()).clamp(min=1e-12)
        key = key + 1e-6 * (t - t.min()) / span
    order = torch.argsort(key, descending=True, stable=True)
    return [int(i) for i in order[:k] if minimum is None or scores[i] > minimum]
