"""Depth for the shards: each frame's depth map re-rendered in the colour camera at shard size.

``hgloc prepare --depth`` stores ``depth (N, h, w) uint16`` millimetres (``0`` = no
measurement) *in the colour camera* at the shard resolution, and the manifest's ``depth``
block holds that camera's intrinsics at the shard resolution (:func:`manifest_block`).

Two depth cameras (``--depth-camera``, :data:`DEPTH_CAMERAS`):

- ``kinect`` (7-Scenes, the default): the raw depth maps are the Kinect depth camera's
  (:data:`~hgloc.data.readers.sevenscenes.layout.DEPTH_INTRINSICS`), not registered to the
  colour image (:data:`~hgloc.data.readers.sevenscenes.layout.COLOR_INTRINSICS`,
  :data:`~hgloc.data.readers.sevenscenes.layout.COLOR_FROM_DEPTH`); the 7-Scenes poses are
  the depth camera's, so ``label_from_color = inv(COLOR_FROM_DEPTH)``.
- ``synth`` (``hgloc synth``): depth and colour share one camera, the renderer's (the
  Kinect's ``fx = fy = 585`` at 640x480, scaled to the image size); ``label_from_color`` is
  the identity.

Every measured depth pixel is projected into the colour camera with a z-buffer
(:func:`hgloc.views.register_depth`). When the shard is no larger than the colour image
(the usual case: 640x480 -> 341x256) the projection goes straight into the shard-sized
colour camera: each shard pixel takes the nearest of the depth points that land in it, i.e.
**min-pooling of the valid depths** in its footprint (no cracks, foreground kept at edges).
When the shard is larger (an upscale, as the tests' tiny scenes), the depth is registered
at the colour image's size and upscaled nearest-neighbour.
"""

from __future__ import annotations

import functools

import numpy as np
import torch
import torch.nn.functional as F

from hgloc.data.prepare.config import DEPTH_CAMERAS
from hgloc.data.readers.sevenscenes.layout import (
    COLOR_FROM_DEPTH,
    COLOR_INTRINSICS,
    DEPTH_INTRINSICS,
    KINECT_INTRINSICS,
)
from hgloc.views import register_depth

__all__ = ["manifest_block", "register_to_shard", "scale_intrinsics"]

#: The size (H, W) at which the Kinect constants are given.
_KINECT_SIZE = (480, 640)


def scale_intrinsics(k: dict, from_size, to_size) -> dict:
    """Return pinhole ``{fx, fy, cx, cy}`` for an image rescaled from ``(H, W)`` to ``(h, w)``.

    Pixel centres are at integer coordinates, so a rescale by ``s`` maps ``u`` to
    ``(u + 0.5) s - 0.5`` (what a resize with ``align_corners=False`` does).
    """
    sy, sx = to_size[0] / from_size[0], to_size[1] / from_size[1]
    return {"fx": k["fx"] * sx, "fy": k["fy"] * sy,
            "cx": (k["cx"] + 0.5) * sx - 0.5, "cy": (k["cy"] + 0.5) * sy - 0.5}  # fmt: skip


def _matrix(k: dict) -> torch.Tensor:
    return torch.tensor([[k["fx"], 0.0, k["cx"]], [0.0, k["fy"], k["cy"]], [0.0, 0.0, 1.0]])


def _source_cameras(camera: str, color_size) -> tuple[dict, dict, np.ndarray]:
    """``(depth intrinsics at 640x480 or None, colour intrinsics at color_size, color_from_depth)``."""
    if camera == "kinect":
        color = scale_intrinsics(COLOR_INTRINSICS, _KINECT_SIZE, color_size)
        return DEPTH_INTRINSICS, color, np.array(COLOR_FROM_DEPTH)
    if camera == "synth":  # hgloc.synth.render.intrinsics_matrix: 585 scaled by W/640, H/480
        sy, sx = color_size[0] / _KINECT_SIZE[0], color_size[1] / _KINECT_SIZE[1]
        k = KINECT_INTRINSICS
        color = {"fx": k["fx"] * sx, "fy": k["fy"] * sy, "cx": k["cx"] * sx, "cy": k["cy"] * sy}
        return None, color, np.eye(4)
    raise ValueError(f"depth camera must be one of {DEPTH_CAMERAS}, got {camera!r}")


@functools.lru_cache(maxsize=8)
def _cameras(camera: str, depth_size, color_size, shard_size):
    """The matrices of one registration: ``(K_depth, K_target, color_from_depth, target_size)``."""
    k_depth, k_color, color_from_depth = _source_cameras(camera, color_size)
    # The depth camera: the Kinect's at the depth map's own size, or the colour camera itself.
    if k_depth is None:
        k_depth = scale_intrinsics(k_color, color_size, depth_size)
    else:
        k_depth = scale_intrinsics(k_depth, _KINECT_SIZE, depth_size)
    upscale = shard_size[0] > color_size[0] or shard_size[1] > color_size[1]
    target = tuple(color_size) if upscale else tuple(shard_size)
    k_target = scale_intrinsics(k_color, color_size, target)
    T = torch.from_numpy(color_from_depth).float()[None]
    return _matrix(k_depth)[None], _matrix(k_target)[None], T, target


def register_to_shard(depth_u16: np.ndarray, camera: str, color_size, shard_size) -> np.ndarray:
    """Return one frame's depth in the colour camera at ``shard_size``, uint16 mm, 0 = none.

    Args:
        depth_u16: the raw ``(H_d, W_d)`` depth map, millimetres, ``0`` and ``65535`` invalid.
        camera: a :data:`DEPTH_CAMERAS` value.
        color_size: ``(H, W)`` of the frame's colour image.
        shard_size: ``(h, w)`` of the stored image.
    """
    K_depth, K_target, color_from_depth, target = _cameras(
        camera, tuple(depth_u16.shape), tuple(color_size), tuple(shard_size)
    )
    mm = torch.from_numpy(depth_u16.astype(np.float32))
    metres = torch.where(mm >= 65535, 0.0, mm / 1000.0)[None, None]
    z = register_depth(metres, K_depth, K_target, color_from_depth, target)
    if target != tuple(shard_size):
        z = F.interpolate(z, size=tuple(shard_size), mode="nearest-exact")
    return torch.round(z[0, 0] * 1000).clamp(0, 65534).numpy().astype(np.uint16)


def manifest_block(camera: str, color_size, shard_size) -> dict:
    """The manifest's ``depth`` entry of a scene prepared with depth (docs/data-format.md).

    ``intrinsics`` are the colour camera's at the shard size ``[h, w]``; ``label_from_color``
    is the colour camera in the frame of the camera the stored poses describe (what
    :func:`hgloc.views.moved_label` takes).
    """
    _, k_color, color_from_depth = _source_cameras(camera, color_size)
    k = scale_intrinsics(k_color, color_size, shard_size)
    label_from_color = np.linalg.inv(color_from_depth) if camera == "kinect" else np.eye(4)
    return {
        "registered": True,
        "camera": camera,
        "units": "mm",
        "invalid": 0,
        "image_size": [int(v) for v in shard_size],
        "intrinsics": {key: float(v) for key, v in k.items()},
        "label_from_color": label_from_color.tolist(),
    }
