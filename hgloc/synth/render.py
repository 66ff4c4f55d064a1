"""Rendering the room: a pinhole camera, vectorised ray casting and Lambertian shading.

The camera is the Kinect-like pinhole of 7-Scenes (``fx = fy = 585``, ``cx, cy = 320, 240`` at
640 x 480; scaled with the image size) with OpenCV axes: x right, y down, z forward. Pixel
``(u, v)`` with integer coordinates is the centre of a pixel (OpenCV convention), so a pixel
back-projects to ``depth * K^-1 [u, v, 1]``. Rendering is vectorised ray casting (slab method)
of all pixels of a frame at once with torch, under a directional and a point light (no
shadows).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from kornia.geometry import create_meshgrid
from kornia.geometry.camera import unproject_points

from hgloc.data.readers.sevenscenes.layout import KINECT_INTRINSICS
from hgloc.geometry import as_tensor
from hgloc.synth.room import Room, scene_tables

__all__ = [
    "INVALID_DEPTH",
    "MAX_DEPTH_M",
    "MIN_DEPTH_M",
    "check_image_size",
    "intrinsics_matrix",
    "render_frames",
]

#: Depth beyond this range (metres) is stored as :data:`INVALID_DEPTH`, like a Kinect's.
MAX_DEPTH_M = 4.0
#: Depth below this range (metres) is stored as :data:`INVALID_DEPTH`.
MIN_DEPTH_M = 0.4
#: The value of invalid depth pixels, as in the real 7-Scenes depth maps.
INVALID_DEPTH = 65535


def intrinsics_matrix(image_size: tuple[int, int] = (480, 640), intrinsics=None) -> torch.Tensor:
    """Return the ``(3, 3)`` float64 camera matrix ``K`` for ``image_size`` ``(H, W)``.

    Args:
        image_size: ``(H, W)`` in pixels.
        intrinsics: a ``(3, 3)`` matrix, a dict with ``fx, fy, cx, cy``, or ``None`` for the
            7-Scenes Kinect intrinsics (at 640 x 480) scaled by ``W / 640`` and ``H / 480``.
    """
    if intrinsics is None:
        sx, sy = image_size[1] / 640.0, image_size[0] / 480.0
        k = KINECT_INTRINSICS
        intrinsics = {
            "fx": k["fx"] * sx,
            "fy": k["fy"] * sy,
            "cx": k["cx"] * sx,
            "cy": k["cy"] * sy,
        }
    if isinstance(intrinsics, dict):
        i = intrinsics
        return torch.tensor(
            [[i["fx"], 0.0, i["cx"]], [0.0, i["fy"], i["cy"]], [0.0, 0.0, 1.0]], dtype=torch.float64
        )
    K = as_tensor(intrinsics, torch.float64)
    if K.shape != (3, 3):
        raise ValueError(
            f"intrinsics must be a (3, 3) matrix or fx/fy/cx/cy dict, got {tuple(K.shape)}"
        )
    return K


def _camera_rays(K: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Return per-pixel ray directions ``(H, W, 3)`` in camera axes, scaled so that ``z = 1``."""
    # Integer pixel coordinates are pixel centres (OpenCV); z = 1 makes the ray parameter of a
    # hit its z-depth, which is what a Kinect measures.
    uv = create_meshgrid(height, width, normalized_coordinates=False, dtype=torch.float64)
    ones = torch.ones(height * width, 1, dtype=torch.float64)
    return unproject_points(uv.reshape(-1, 2), ones, K).float().reshape(height, width, 3)


def _box_rects(world_from_cam: torch.Tensor, K: torch.Tensor, height: int, width: int, boxes):
    """Return ``(m, v0, v1, u0, u1)`` per object box: a pixel rectangle holding its image.

    Boxes wholly behind the camera are left out; a box straddling the image plane gets the
    whole image. Ray casting then tests each box only inside its rectangle, which saves most
    of the work since objects cover a small part of most frames.
    """
    R, origin = world_from_cam[:3, :3].double(), world_from_cam[:3, 3].double()
    corners = torch.stack(
        [boxes[:, [a, b, c], [0, 1, 2]] for a in (0, 1) for b in (0, 1) for c in (0, 1)], dim=1
    )  # (B, 8, 3)
    cam = (corners - origin) @ R  # rows are R^T (x - origin): corners in camera axes
    z = cam[..., 2]
    pix = cam @ K.T
    pix = pix[..., :2] / z.clamp_min(1e-9)[..., None]
    rects = []
    for m in range(len(boxes)):
        if bool((z[m] <= 0).all()):
            continue
        if bool((z[m] <= 1e-6).any()):
            rects.append((m, 0, height, 0, width))
            continue
        u0, v0 = (math.floor(c) - 1 for c in pix[m].amin(dim=0).tolist())
        u1, v1 = (math.ceil(c) + 2 for c in pix[m].amax(dim=0).tolist())
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, width), min(v1, height)
        if u0 < u1 and v0 < v1:
            rects.append((m, v0, v1, u0, u1))
    return rects


def _hit(origin: torch.Tensor, dirs: torch.Tensor, scene: dict, rects):
    """Return the z-depth ``(H, W)`` and face id ``(H, W)`` of the first surface along each ray.

    Args:
        origin: camera centre ``(3,)``.
        dirs: world ray directions ``(H, W, 3)`` whose camera z component is 1.
        scene: :func:`~hgloc.synth.room.scene_tables`.
        rects: :func:`_box_rects` of this camera.
    """
    # Exact zeros would make 0 * inf = nan in the slab tests below.
    dirs = torch.where(dirs.abs() < 1e-9, torch.full_like(dirs, 1e-9), dirs)
    inv = 1.0 / dirs
    room = scene["room"]
    # Room: the camera is inside, so each ray leaves through the nearest exit plane.
    t_room, k = ((torch.where(dirs > 0, room[1], room[0]) - origin) * inv).min(dim=-1)
    face_room = 2 * k + (dirs.gather(-1, k[..., None])[..., 0] > 0).long()
    # Objects: slab method, each box against the rays of its rectangle only.
    t_obj = torch.full_like(t_room, math.inf)
    face_obj = torch.zeros_like(face_room)
    boxes = scene["boxes"]
    for m, v0, v1, u0, u1 in rects:
        d, iv = dirs[v0:v1, u0:u1], inv[v0:v1, u0:u1]
        t1, t2 = (boxes[m, 0] - origin) * iv, (boxes[m, 1] - origin) * iv
        near, k = torch.minimum(t1, t2).max(dim=-1)
        far = torch.maximum(t1, t2).amin(dim=-1)
        t_best = t_obj[v0:v1, u0:u1]
        hit = (near <= far) & (near > 0) & (near < t_best)
        # A ray going +k enters a box through its low face (side 0).
        face = 6 + 6 * m + 2 * k + (d.gather(-1, k[..., None])[..., 0] < 0).long()
        t_best.copy_(torch.where(hit, near, t_best))
        face_best = face_obj[v0:v1, u0:u1]
        face_best.copy_(torch.where(hit, face, face_best))
    use_obj = t_obj < t_room
    return torch.where(use_obj, t_obj, t_room), torch.where(use_obj, face_obj, face_room)


def _shade(points: torch.Tensor, face: torch.Tensor, scene: dict) -> torch.Tensor:
    """Return colours ``(3, P)`` in [0, 1] of hit ``points`` ``(P, 3)``: albedo times shading."""
    # One lookup of a packed per-face table is ~4x cheaper than one per field.
    row = scene["table"].index_select(0, face)  # (P, 12)
    uv = points.gather(1, row[:, :2].long()) * row[:, 2:4] + row[:, 4:6]  # texels in the tile
    # Clamp half a texel inside the tile so bilinear filtering never bleeds into a neighbour.
    tx = row[:, 6] + uv[:, 0].clamp(0.5, None).minimum(row[:, 8] - 0.5)
    ty = row[:, 7] + uv[:, 1].clamp(0.5, None).minimum(row[:, 9] - 0.5)
    atlas = scene["atlas"]
    grid = torch.stack([tx * (2 / atlas.shape[-1]) - 1, ty * (2 / atlas.shape[-2]) - 1], dim=-1)
    albedo = F.grid_sample(atlas, grid[None, None], mode="bilinear", align_corners=False)[0, :, 0]
    normal = row[:, 10:13]
    sun = torch.tensor([0.35, -0.55, 0.76])  # unit, from above and to one side
    to_lamp = torch.tensor([0.6, 0.4, 2.45]) - points
    dist2 = (to_lamp * to_lamp).sum(-1)
    lamp = (normal * to_lamp).sum(-1).clamp_min(0) / dist2.sqrt()
    sunlit = (normal * sun).sum(-1).clamp_min(0)
    light = 0.38 + 0.32 * sunlit + 1.1 * lamp / (1 + 0.25 * dist2)
    return (albedo * light).clamp(0, 1)


def _render_one(world_from_cam: torch.Tensor, rays_cam: torch.Tensor, K: torch.Tensor, scene):
    """Return ``(rgb (3, H*W) float, z-depth (H*W,) metres)`` of one camera.

    ``rays_cam`` ``(H, W, 3)`` are :func:`_camera_rays`; ``world_from_cam`` is float32.
    """
    R, origin = world_from_cam[:3, :3], world_from_cam[:3, 3]
    # Explicit sums instead of a matmul keep results bit-identical whatever BLAS does.
    dirs = rays_cam[..., :1] * R[:, 0] + rays_cam[..., 1:2] * R[:, 1] + rays_cam[..., 2:] * R[:, 2]
    rects = _box_rects(world_from_cam, K, *rays_cam.shape[:2], scene["boxes64"])
    depth, face = _hit(origin, dirs, scene, rects)
    depth, face, dirs = depth.reshape(-1), face.reshape(-1), dirs.reshape(-1, 3)
    points = origin + depth[:, None] * dirs
    return _shade(points, face, scene), depth


def render_frames(
    world_from_cam,
    image_size: tuple[int, int] = (480, 640),
    intrinsics=None,
    room: Room | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Return colour and depth images of the synthetic room seen from cameras.

    Args:
        world_from_cam: camera-to-world poses ``(N, 4, 4)`` (or one ``(4, 4)``), OpenCV camera
            axes (x right, y down, z forward), metres; cameras must be inside the room.
        image_size: ``(H, W)`` in pixels.
        intrinsics: see :func:`intrinsics_matrix` (default: Kinect, scaled to ``image_size``).
        room: the room to render (default :data:`~hgloc.synth.room.DEFAULT_ROOM`); the poses
            are in its frame.

    Returns:
        ``rgb`` ``(N, 3, H, W)`` uint8 and ``depth_mm`` ``(N, H, W)`` uint16: z-depth (along the
        optical axis) in millimetres, :data:`INVALID_DEPTH` outside
        ``[MIN_DEPTH_M, MAX_DEPTH_M]``.
    """
    T = as_tensor(world_from_cam, torch.float64)
    if T.shape == (4, 4):
        T = T[None]
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"world_from_cam must have shape (N, 4, 4), got {tuple(T.shape)}")
    height, width = check_image_size(image_size)
    K = intrinsics_matrix((height, width), intrinsics)
    rays = _camera_rays(K, height, width)
    scene = scene_tables(room)
    rgb = torch.empty(len(T), 3, height, width, dtype=torch.uint8)
    depth_mm = torch.empty(len(T), height, width, dtype=torch.uint16)
    for n, pose in enumerate(T.float()):
        color, z = _render_one(pose, rays, K, scene)
        rgb[n] = (color * 255 + 0.5).to(torch.uint8).reshape(3, height, width)
        valid = (z >= MIN_DEPTH_M) & (z <= MAX_DEPTH_M)
        mm = torch.where(valid, torch.round(z * 1000), torch.full_like(z, INVALID_DEPTH))
        depth_mm[n] = mm.to(torch.int32).to(torch.uint16).reshape(height, width)
    return rgb, depth_mm


def check_image_size(image_size) -> tuple[int, int]:
    """Return ``(H, W)`` as ints, or raise ``ValueError`` for anything but two positive sizes.

    Args:
        image_size: ``(H, W)``, pixels (any pair of integer-like values).
    """
    try:
        height, width = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"image_size must be (H, W), got {image_size!r}") from None
    if height < 1 or width < 1:
        raise ValueError(f"image_size must be positive, got {image_size!r}")
    return height, width
