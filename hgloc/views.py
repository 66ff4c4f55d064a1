"""Novel-view synthesis from RGB-D frames, and the pose labels of the synthesised views.

A training frame (colour image, depth map, label pose) is re-rendered from a slightly moved
camera: the depth is forward-splatted into the moved camera with a z-buffer, small holes are
filled, and the colour is backward-warped from the source image. Pixels the source does not
see are marked invalid. :func:`moved_label` gives the moved camera's label in the labels'
own convention, including the 7-Scenes case where the labels are the pose of the *depth*
camera while the image comes from the *colour* camera.

Conventions (``docs/conventions.md``):

- Frames are named in variables: ``dst_from_src`` maps points in the source camera frame to
  the destination camera frame, ``x_dst = R x_src + t``; a label is ``world_from_cam``.
- Cameras are OpenCV pinholes (x right, y down, z forward), intrinsics ``K`` ``(B, 3, 3)``,
  pixel centres at integer coordinates (kornia's convention).
- Depth is the camera-frame ``z`` in metres, ``0`` where there is no measurement.
- Everything is batched, any device; float32 (or float64) in, the same dtype out.

Only ``torch``, ``kornia``, ``hgloc.geometry`` and ``hgloc.core.shapes`` are imported.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from kornia.geometry.camera import project_points
from kornia.geometry.conversions import axis_angle_to_rotation_matrix
from kornia.geometry.depth import depth_to_3d_v2, warp_frame_depth
from kornia.geometry.linalg import inverse_transformation, transform_points

from hgloc.core.shapes import check_shape
from hgloc.geometry import matrix_to_pose, pose_to_matrix

__all__ = [
    "DEPTH_TOLERANCE",
    "fill_depth_holes",
    "moved_label",
    "moved_pose",
    "perturbation",
    "random_perturbation",
    "register_depth",
    "warp_view",
]

#: Default relative depth tolerance of the checks in :func:`warp_view`: a warped pixel is
#: valid when the source depths where it lands are within this fraction of the point's own
#: source-camera depth. The splat moves a depth by up to a pixel along the surface (a few
#: per cent on slanted surfaces at 24x32, far less at 256 px) and Kinect noise is ~1%;
#: real depth edges (an object in front of a wall) differ by far more.
DEPTH_TOLERANCE = 0.05

#: Splat radius of :func:`warp_view` (pixels): the 2x2 footprint. Rounding to the nearest
#: pixel lets the background show through a foreground edge (or a crack) that no foreground
#: point happens to round into, and the occlusion check cannot catch it (the source does see
#: that background point); the wider footprint fattens the foreground instead, and the
#: occlusion check rejects the fattened pixels.
_SPLAT_RADIUS = 0.999

#: Points closer than this to the camera plane (metres) are not projected.
_MIN_Z = 1e-6


def _rigid(T: torch.Tensor, name: str, batch: int, dtype: torch.dtype) -> torch.Tensor:
    check_shape(T, "B, 4, 4", name)
    if T.shape[0] != batch:
        raise ValueError(f"{name} must have batch size {batch}, got {T.shape[0]}")
    return T.to(dtype)


def _intrinsics(K: torch.Tensor, name: str, batch: int, dtype: torch.dtype) -> torch.Tensor:
    check_shape(K, "B, 3, 3", name)
    if K.shape[0] != batch:
        raise ValueError(f"{name} must have batch size {batch}, got {K.shape[0]}")
    return K.to(dtype)


def register_depth(
    depth: torch.Tensor,
    K_depth: torch.Tensor,
    K_color: torch.Tensor,
    color_from_depth: torch.Tensor,
    color_size: tuple[int, int],
    *,
    radius: float = 0.5,
) -> torch.Tensor:
    """Re-render a depth map in another (colour) camera by forward splatting with a z-buffer.

    Every measured depth pixel is back-projected (:func:`kornia.geometry.depth.depth_to_3d_v2`),
    moved into the colour frame (:func:`kornia.geometry.linalg.transform_points`) and
    projected (:func:`kornia.geometry.camera.project_points`). It claims the colour pixels
    whose centres lie within ``radius`` of its projection in both ``u`` and ``v``: with the
    default ``0.5`` that is the nearest pixel (rounding; an exact tie claims both); a radius
    just under 1 gives the bilinear 2x2 footprint, which leaves no cracks in a surface seen
    up to twice as large.
    Where several points claim one pixel the nearest (smallest ``z``) wins, computed with
    ``scatter_reduce("amin")`` over the flattened batch of pixels. Points behind the colour
    camera are dropped; pixels claimed by no point are ``0``. No holes are filled (see
    :func:`fill_depth_holes`).

    Args:
        depth: ``(B, 1, h, w)`` depth-camera ``z`` in metres, ``0`` = no measurement.
        K_depth: ``(B, 3, 3)`` depth-camera intrinsics.
        K_color: ``(B, 3, 3)`` colour-camera intrinsics.
        color_from_depth: ``(B, 4, 4)`` rigid transform taking depth-frame points to the
            colour frame (the depth -> RGB extrinsic).
        color_size: ``(H, W)`` of the colour image.
        radius: splat radius in pixels, in ``[0.5, 1)``.

    Returns:
        ``(B, 1, H, W)`` colour-camera ``z`` in metres (depth's dtype), ``0`` where empty.
    """
    check_shape(depth, "B, 1, h, w", "depth")
    if not 0.5 <= radius < 1:
        raise ValueError(f"radius must be in [0.5, 1), got {radius}")
    B, dtype = depth.shape[0], depth.dtype
    K_depth = _intrinsics(K_depth, "K_depth", B, dtype)
    K_color = _intrinsics(K_color, "K_color", B, dtype)
    color_from_depth = _rigid(color_from_depth, "color_from_depth", B, dtype)
    H, W = (int(s) for s in color_size)
    points = depth_to_3d_v2(depth[:, 0], K_depth).reshape(B, -1, 3)  # depth frame
    points = transform_points(color_from_depth, points)  # colour frame, (B, N, 3)
    return _splat(points, depth.reshape(B, -1) > 0, K_color, (H, W), radius)


def _splat(points, measured, K, size, radius) -> torch.Tensor:
    """z-buffer camera-frame ``points`` ``(B, N, 3)`` (where ``measured``) to ``(B, 1, H, W)``."""
    (B, _, _), (H, W), dtype = points.shape, size, points.dtype
    z = points[..., 2]
    uv = project_points(points, K)  # (B, N, 2)
    ok = measured & (z > _MIN_Z) & torch.isfinite(uv).all(-1)
    uv = torch.where(ok[..., None], uv, -2.0)  # dropped points fall outside the image
    # Candidate pixels: floor and floor + 1 in each axis, kept within `radius`.
    offsets = torch.tensor([[0, 0], [1, 0], [0, 1], [1, 1]], dtype=dtype, device=points.device)
    pixel = torch.floor(uv)[:, None] + offsets[None, :, None]  # (B, 4, N, 2)
    u, v = pixel[..., 0], pixel[..., 1]
    keep = ok[:, None] & ((pixel - uv[:, None]).abs() <= radius).all(-1)
    keep &= (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
    first = torch.arange(B, device=points.device)[:, None, None] * (H * W)
    index = first + torch.where(keep, v, 0).long() * W + torch.where(keep, u, 0).long()
    index = torch.where(keep, index, B * H * W)  # dropped candidates go to one spare slot
    zbuf = torch.full((B * H * W + 1,), math.inf, dtype=dtype, device=points.device)
    zbuf = zbuf.scatter_reduce(0, index.reshape(-1), z[:, None].expand_as(u).reshape(-1), "amin")
    zbuf = zbuf[:-1].reshape(B, 1, H, W)
    return torch.where(torch.isinf(zbuf), torch.zeros_like(zbuf), zbuf)


def fill_depth_holes(depth: torch.Tensor, hole_size: int = 3) -> torch.Tensor:
    """Fill small holes of a depth map with the median of their measured neighbours.

    A pixel with depth ``0`` whose ``hole_size x hole_size`` window (centred on it) holds
    measured depths in at least half of its other ``hole_size**2 - 1`` pixels takes their
    median (the lower one for an even count); other pixels are unchanged. This closes the
    one-pixel cracks forward splatting leaves (and holes up to ``hole_size - 1`` wide) while
    larger holes, such as disocclusions, only lose their ragged border. Measured pixels are
    never changed. ``hole_size=1`` fills nothing.

    Args:
        depth: ``(B, 1, H, W)`` metres, ``0`` = no measurement.
        hole_size: odd window size, at least 1.

    Returns:
        ``(B, 1, H, W)`` depth with the small holes filled.
    """
    check_shape(depth, "B, 1, H, W", "depth")
    if hole_size < 1 or hole_size % 2 == 0:
        raise ValueError(f"hole_size must be an odd integer >= 1, got {hole_size}")
    if hole_size == 1:
        return depth
    B, _, H, W = depth.shape
    r = hole_size // 2
    measured = torch.where(depth > 0, depth, math.nan)
    windows = F.unfold(F.pad(measured, (r, r, r, r), value=math.nan), hole_size)  # (B, k*k, HW)
    count = (~torch.isnan(windows)).sum(dim=1)
    median = windows.nanmedian(dim=1).values
    fill = (count >= (hole_size * hole_size - 1) // 2).reshape(B, 1, H, W) & (depth <= 0)
    return torch.where(fill, median.reshape(B, 1, H, W), depth)


def _fill_value(fill, batch: int, channels: int, like: torch.Tensor) -> torch.Tensor:
    if fill is None:
        return torch.zeros(1, channels, 1, 1, dtype=like.dtype, device=like.device)
    fill = torch.as_tensor(fill, dtype=like.dtype, device=like.device)
    if fill.ndim == 0:
        return fill.reshape(1, 1, 1, 1)
    if fill.ndim == 1 and fill.shape[0] == channels:
        return fill.reshape(1, channels, 1, 1)
    if fill.ndim == 2 and tuple(fill.shape) in ((batch, channels), (1, channels)):
        return fill.reshape(-1, channels, 1, 1)
    raise ValueError(
        f"fill must have shape ({channels},) or ({batch}, {channels}), got {tuple(fill.shape)}"
    )


def warp_view(
    image: torch.Tensor,
    depth: torch.Tensor,
    K: torch.Tensor,
    dst_from_src: torch.Tensor,
    *,
    fill=None,
    hole_size: int = 3,
    depth_tolerance: float = DEPTH_TOLERANCE,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Render an RGB-D frame from a moved camera with the same intrinsics.

    1. The source depth is forward-splatted into the destination camera with a z-buffer
       (:func:`register_depth` with ``K`` for both cameras and a 2x2 footprint, so that the
       nearer surface also wins at its edges) and its small holes are filled
       (:func:`fill_depth_holes` with ``hole_size``).
    2. The colour is backward-warped with :func:`kornia.geometry.depth.warp_frame_depth`,
       which takes the *destination* depth and ``src_trans_dst`` = ``src_from_dst`` (the
       inverse of ``dst_from_src``): each destination pixel is back-projected with its depth,
       moved into the source frame, projected, and the source image sampled there
       bilinearly (``align_corners=True``, zero padding).
    3. A destination pixel is valid when it has a depth, its point lies in front of the
       source camera and projects inside the source image (``[0, W-1] x [0, H-1]``), the
       source has measured depth in at least half of its bilinear footprint, and that depth
       agrees with the point's own source-frame ``z``: the mean of the measured depths in
       the footprint (bilinear weights) must be within ``depth_tolerance * z`` of ``z`` (the
       occlusion check: a point hidden behind a nearer surface in the source fails it), and
       their standard deviation must be at most ``depth_tolerance * z`` (no colour blended
       across a depth edge by more than a few per cent).

    Args:
        image: ``(B, C, H, W)`` float source image (typically ``C = 3``).
        depth: ``(B, 1, H, W)`` source-camera ``z`` in metres, ``0`` = no measurement.
        K: ``(B, 3, 3)`` intrinsics of both cameras.
        dst_from_src: ``(B, 4, 4)`` rigid transform taking source-camera points to the
            destination (moved) camera, e.g. from :func:`random_perturbation`.
        fill: value of invalid pixels, a scalar, ``(C,)`` or ``(B, C)`` (e.g. the dataset
            mean on the 0..1 scale, so that invalid pixels normalise to zero); ``None``
            gives ``0``.
        hole_size: window of :func:`fill_depth_holes` (odd; ``1`` disables filling).
        depth_tolerance: relative tolerance of the depth checks (:data:`DEPTH_TOLERANCE`).

    Returns:
        ``(image, valid)``: the ``(B, C, H, W)`` destination image (``fill`` where invalid)
        and the ``(B, 1, H, W)`` bool mask of valid pixels.
    """
    check_shape(image, "B, C, H, W", "image")
    B, C, H, W = image.shape
    dtype = image.dtype
    check_shape(depth, f"{B}, 1, {H}, {W}", "depth")
    depth = depth.to(dtype)
    K = _intrinsics(K, "K", B, dtype)
    dst_from_src = _rigid(dst_from_src, "dst_from_src", B, dtype)
    depth_dst = register_depth(depth, K, K, dst_from_src, (H, W), radius=_SPLAT_RADIUS)
    depth_dst = fill_depth_holes(depth_dst, hole_size)
    colour, valid = _backward_warp(image, depth, depth_dst, K, dst_from_src, depth_tolerance)
    out = torch.where(valid, colour, _fill_value(fill, B, C, image))
    return out, valid


def _backward_warp(image, depth, depth_dst, K, dst_from_src, tolerance):
    """Sample ``image`` at the destination pixels of ``depth_dst``; return ``(colour, valid)``."""
    (B, C, H, W), dtype = image.shape, image.dtype
    src_from_dst = inverse_transformation(dst_from_src)
    measured = (depth > 0).to(dtype)
    d = depth * measured
    stack = torch.cat([image, d, d * d, measured, torch.ones_like(depth)], dim=1)
    sampled = warp_frame_depth(stack, depth_dst, src_from_dst, K)
    colour, d_sum, d2_sum, weight, inside = sampled.split([C, 1, 1, 1, 1], dim=1)
    points = depth_to_3d_v2(depth_dst[:, 0], K).reshape(B, -1, 3)
    z_src = transform_points(src_from_dst, points)[..., 2].reshape(B, 1, H, W)
    # Mean and spread of the measured source depths in the bilinear footprint.
    mean = d_sum / weight.clamp_min(1e-6)
    spread = (d2_sum / weight.clamp_min(1e-6) - mean * mean).clamp_min(0).sqrt()
    valid = (depth_dst > 0) & (z_src > _MIN_Z) & (inside >= 1 - 1e-4) & (weight >= 0.5)
    valid &= ((mean - z_src).abs() <= tolerance * z_src) & (spread <= tolerance * z_src)
    return colour, valid


def perturbation(shift: torch.Tensor, axis_angle: torch.Tensor) -> torch.Tensor:
    """Return the ``(B, 4, 4)`` ``newcam_from_cam`` (= ``dst_from_src``) of a camera motion.

    The moved camera has its centre at ``shift`` and its axes rotated by ``axis_angle``, both
    expressed in the original camera's frame: ``cam_from_newcam = [R(axis_angle) | shift]``,
    and the result is its inverse, ready for :func:`warp_view` and :func:`moved_label`.

    Args:
        shift: ``(B, 3)`` new camera centre in the original camera frame, metres.
        axis_angle: ``(B, 3)`` rotation vector (axis times angle in radians) of the new
            camera's axes relative to the original ones
            (:func:`kornia.geometry.conversions.axis_angle_to_rotation_matrix`).
    """
    check_shape(shift, "B, 3", "shift")
    check_shape(axis_angle, f"{shift.shape[0]}, 3", "axis_angle")
    B = shift.shape[0]
    cam_from_newcam = torch.zeros(B, 4, 4, dtype=shift.dtype, device=shift.device)
    cam_from_newcam[:, :3, :3] = axis_angle_to_rotation_matrix(axis_angle.to(shift))
    cam_from_newcam[:, :3, 3] = shift
    cam_from_newcam[:, 3, 3] = 1
    return inverse_transformation(cam_from_newcam)


def _unit_vectors(generator: torch.Generator, batch: int, dtype: torch.dtype) -> torch.Tensor:
    v = torch.randn(batch, 3, generator=generator, dtype=dtype)
    n = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    # A zero draw (probability 0) would have no direction: use +x instead of NaN.
    return torch.where(n > 0, v / n.clamp_min(1e-30), torch.tensor([1.0, 0.0, 0.0], dtype=dtype))


def random_perturbation(
    generator: torch.Generator,
    batch: int,
    shift_m: float,
    rot_deg: float,
    *,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Draw ``batch`` random camera motions as ``(B, 4, 4)`` ``newcam_from_cam`` matrices.

    Each motion moves the camera centre in a uniformly random direction by a distance drawn
    uniformly from ``[0, shift_m]`` and rotates the camera about a uniformly random axis by
    an angle drawn uniformly from ``[0, rot_deg]`` degrees (see :func:`perturbation` for the
    frames). The draws use ``generator`` on the CPU (so a seed gives the same motions on any
    device); the result is moved to ``device``.

    Args:
        generator: a CPU :class:`torch.Generator`.
        batch: number of motions ``B``.
        shift_m: largest camera-centre displacement, metres (``>= 0``).
        rot_deg: largest rotation angle, degrees (``>= 0``).
        device: device of the result (CPU by default).
        dtype: dtype of the result.

    Returns:
        ``(B, 4, 4)`` ``dst_from_src`` matrices for :func:`warp_view`.
    """
    if shift_m < 0 or rot_deg < 0:
        raise ValueError(f"shift_m and rot_deg must be >= 0, got {shift_m} and {rot_deg}")
    shift = _unit_vectors(generator, batch, dtype)
    shift = shift * (shift_m * torch.rand(batch, 1, generator=generator, dtype=dtype))
    angle = math.radians(rot_deg) * torch.rand(batch, 1, generator=generator, dtype=dtype)
    axis_angle = _unit_vectors(generator, batch, dtype) * angle
    dst_from_src = perturbation(shift, axis_angle)
    return dst_from_src if device is None else dst_from_src.to(device)


def moved_pose(
    world_from_label: torch.Tensor,
    dst_from_src: torch.Tensor,
    label_from_color: torch.Tensor | None = None,
) -> torch.Tensor:
    """Return the label matrix ``(*, 4, 4)`` of a camera moved by ``dst_from_src``.

    ``dst_from_src`` moves the camera that took the image (the colour camera). The labels
    describe the *label camera*, related to it by the fixed ``label_from_color`` (the colour
    camera expressed in the label camera's frame). The moved colour camera is
    ``world_from_label @ label_from_color @ color_from_newcolor``; its label is that times
    ``inv(label_from_color)``::

        world_from_newlabel = world_from_label @ label_from_color
                              @ inv(dst_from_src) @ inv(label_from_color)

    Use ``label_from_color=None`` (identity) when the labels are the colour camera itself:
    synthetic data, SfM/dslam poses. 7-Scenes' original poses are those of the *depth*
    camera: pass the inverse of the Kinect's depth -> RGB extrinsic (``color_from_depth``).

    Args:
        world_from_label: ``(*, 4, 4)`` camera-to-world label matrices.
        dst_from_src: ``(*, 4, 4)`` ``newcolor_from_color`` motions.
        label_from_color: ``(*, 4, 4)`` or ``(4, 4)`` rigid transform, or ``None``.
    """
    check_shape(world_from_label, "*, 4, 4", "world_from_label")
    check_shape(dst_from_src, "*, 4, 4", "dst_from_src")
    dtype = torch.promote_types(world_from_label.dtype, dst_from_src.dtype)
    move = _inverse(dst_from_src.to(dtype))  # color_from_newcolor
    if label_from_color is not None:
        check_shape(label_from_color, "*, 4, 4", "label_from_color")
        label_from_color = label_from_color.to(dtype=dtype, device=move.device)
        move = label_from_color @ move @ _inverse(label_from_color)
    return world_from_label.to(dtype) @ move


def _inverse(T: torch.Tensor) -> torch.Tensor:
    """:func:`inverse_transformation` for any leading dimensions."""
    return inverse_transformation(T.reshape(-1, 4, 4)).reshape(T.shape)


def moved_label(
    q: torch.Tensor,
    t: torch.Tensor,
    dst_from_src: torch.Tensor,
    label_from_color: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Return the ``(q, t)`` label of the camera a warped view was rendered from.

    The label convention is hgloc's (camera-to-world, ``q`` wxyz with ``w >= 0``, ``t`` the
    camera centre); the frames are those of :func:`moved_pose`.

    Args:
        q: ``(*, 4)`` label quaternions.
        t: ``(*, 3)`` label camera centres, metres.
        dst_from_src: ``(*, 4, 4)`` motions given to :func:`warp_view`.
        label_from_color: ``(*, 4, 4)``/``(4, 4)`` colour camera in the label camera's frame,
            or ``None`` (identity).

    Returns:
        ``(q, t)`` of the moved camera, ``(*, 4)`` canonical and ``(*, 3)``.
    """
    T = moved_pose(pose_to_matrix(q, t), dst_from_src, label_from_color)
    return matrix_to_pose(T)
