"""Reference keypoints lifted to 3D through their frame's registered depth.

A keypoint ``(u, v)`` (pixel centres at integer coordinates) of a reference frame takes the
depth of its nearest pixel in the frame's depth map, registered to the colour camera at the
image's size (``hgloc prepare --depth``; metres, ``0`` = no measurement). It is dropped on a
hole (any of the 3x3 pixels around it without depth) and on a depth edge (the 3x3 depths
spread by more than ``edge`` times the nearest of them): there min-pooled registered depth
belongs to the foreground while the keypoint may sit on the background, the commonest
source of a wrong 3D point. The point is ``z K^-1 [u, v, 1]`` in the colour camera frame
(OpenCV axes: x right, y down, z forward); :func:`to_world` moves it into the labels' world.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from kornia.geometry.camera import unproject_points
from kornia.geometry.linalg import transform_points

from hgloc.core.shapes import check_shape

__all__ = ["EDGE_TOLERANCE", "lift_keypoints", "to_world"]

#: Largest relative depth spread over a keypoint's 3x3 neighbourhood (see the module doc).
EDGE_TOLERANCE = 0.05


def lift_keypoints(
    keypoints: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, edge: float = EDGE_TOLERANCE
) -> tuple[torch.Tensor, torch.Tensor]:
    """Return the colour-camera 3D points of keypoints and which of them are valid.

    Args:
        keypoints: ``(N, 2)`` ``(u, v)`` pixels.
        depth: ``(H, W)`` colour-camera ``z`` in metres, ``0`` = none (any float dtype).
        K: ``(3, 3)`` colour intrinsics at ``(H, W)``.
        edge: largest relative 3x3 depth spread (:data:`EDGE_TOLERANCE`).

    Returns:
        ``(points (N, 3) float64 camera frame, valid (N,) bool)``; invalid rows are zeros.
    """
    check_shape(keypoints, "N, 2", "keypoints")
    check_shape(depth, "H, W", "depth")
    check_shape(K, "3, 3", "K")
    H, W = depth.shape
    z = depth.to(torch.float64)[None, None]
    hi = F.max_pool2d(z, 3, stride=1, padding=1)[0, 0]
    lo = -F.max_pool2d(torch.where(z > 0, -z, -torch.inf), 3, stride=1, padding=1)[0, 0]
    hole = F.max_pool2d((z <= 0).to(torch.float64), 3, stride=1, padding=1)[0, 0] > 0
    uv = keypoints.to(torch.float64)
    col, row = uv[:, 0].round().long(), uv[:, 1].round().long()
    inside = (col >= 0) & (col < W) & (row >= 0) & (row < H)
    col, row = col.clamp(0, W - 1), row.clamp(0, H - 1)
    zk = z[0, 0, row, col]
    valid = inside & ~hole[row, col] & (hi[row, col] - lo[row, col] <= edge * lo[row, col])
    points = unproject_points(uv, zk[:, None], K.to(torch.float64))
    return torch.where(valid[:, None], points, 0.0), valid


def to_world(points: torch.Tensor, world_from_color: torch.Tensor) -> torch.Tensor:
    """Return ``(N, 3)`` points moved from a colour camera frame to the world by ``(4, 4)``.

    Args:
        points: ``(N, 3)`` points in the colour camera frame (:func:`lift_keypoints`).
        world_from_color: ``(4, 4)`` rigid transform, the colour camera's camera-to-world pose.
    """
    check_shape(world_from_color, "4, 4", "world_from_color")
    return transform_points(world_from_color[None].to(points.dtype), points[None])[0]
