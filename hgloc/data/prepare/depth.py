"""Depth for the shards: each frame's depth map re-rendered in the colour camera at shard size.

``hgloc prepare --depth`` stores ``depth (N, h, w) uint16`` millimetres (``0`` = no
measurement) *in the colour camera* at the shard resolution, and the manifest's ``depth``
block holds that camera's intrinsics at the shard resolution (:func:`manifest_block`).

Three depth cameras (``--depth-camera``, :data:`DEPTH_CAMERAS`); without the option each
scene gets its own (:func:`hgloc.data.prepare.pipeline.prepare`): ``synth`` for a scene
``hgloc synth`` wrote (:func:`~hgloc.data.readers.synthmark.is_synthetic`: its marker file or
archive comment), else ``12scenes`` for a 12-Scenes room and ``kinect`` for a 7-Scenes scene.

- ``kinect`` (7-Scenes): the raw depth maps are the Kinect depth camera's
  (:data:`~hgloc.data.readers.sevenscenes.layout.DEPTH_INTRINSICS`), not registered to the
  colour image (:data:`~hgloc.data.readers.sevenscenes.layout.COLOR_INTRINSICS`,
  :data:`~hgloc.data.readers.sevenscenes.layout.COLOR_FROM_DEPTH`); the 7-Scenes poses are
  the depth camera's, so ``label_from_color = inv(COLOR_FROM_DEPTH)``.
- ``12scenes`` (12-Scenes): the room's ``info.txt`` (the scene's ``intrinsics``,
  :func:`~hgloc.data.readers.twelvescenes.layout.parse_info`): the depth intrinsics at the
  depth size it gives (640x480 in the real data), the colour ones at the colour size
  (1296x968), which must be the sizes of its depth maps and colour images (an ``info.txt``
  that gives other sizes is refused, naming both: its intrinsics are not these images');
  ``color_from_depth`` from its
  extrinsics (:func:`~hgloc.data.readers.twelvescenes.layout.color_from_depth`: the
  identity; any other is refused, its convention being undocumented). The poses are taken
  as the colour camera's: ``label_from_color`` is the identity.
- ``synth`` (``hgloc synth``, in any layout): depth and colour share one camera, the
  renderer's (the Kinect's ``fx = fy = 585`` at 640x480, scaled to the image size; what a
  synthetic 12-Scenes room's ``info.txt`` holds too); ``label_from_color`` is the identity.

Every measured depth pixel is projected into the colour camera with a z-buffer
(:func:`hgloc.views.register_depth`). When the shard is no larger than the colour image
(the usual case: 7-Scenes' 640x480 -> 341x256, 12-Scenes' 1296x968 -> 343x256 from 640x480
depth maps) the projection goes straight into the shard-sized colour camera: each shard
pixel takes the nearest of the depth points that land in it, i.e. **min-pooling of the
valid depths** in its footprint (no cracks, foreground kept at edges).
When the shard is larger (an upscale, as the tests' tiny scenes), the depth is registered
at the colour image's size and upscaled nearest-neighbour.
"""

from __future__ import annotations

import functools
import json

import numpy as np
import torch
import torch.nn.functional as F

from hgloc.core.errors import DataError
from hgloc.data.prepare.config import DEPTH_CAMERAS, INFO_CAMERA
from hgloc.data.readers.sevenscenes.layout import (
    COLOR_FROM_DEPTH,
    COLOR_INTRINSICS,
    DEPTH_INTRINSICS,
    KINECT_INTRINSICS,
)
from hgloc.data.readers.twelvescenes.layout import color_from_depth as info_color_from_depth
from hgloc.views import register_depth

__all__ = ["manifest_block", "register_to_shard", "scale_intrinsics"]

#: The size (H, W) at which the Kinect constants are given.
_KINECT_SIZE = (480, 640)


def scale_intrinsics(k: dict, from_size, to_size) -> dict:
    """Return pinhole ``{fx, fy, cx, cy}`` for an image rescaled from ``(H, W)`` to ``(h, w)``.

    Pixel centres are at integer coordinates, so a rescale by ``s`` maps ``u`` to
    ``(u + 0.5) s - 0.5`` (what a resize with ``align_corners=False`` does).

    Args:
        k: pinhole intrinsics ``{"fx", "fy", "cx", "cy"}`` in pixels at ``from_size``.
        from_size: ``(H, W)`` the intrinsics are given at, pixels.
        to_size: ``(h, w)`` of the rescaled image, pixels.
    """
    sy, sx = to_size[0] / from_size[0], to_size[1] / from_size[1]
    return {
        "fx": k["fx"] * sx,
        "fy": k["fy"] * sy,
        "cx": (k["cx"] + 0.5) * sx - 0.5,
        "cy": (k["cy"] + 0.5) * sy - 0.5,
    }


def _matrix(k: dict) -> torch.Tensor:
    return torch.tensor([[k["fx"], 0.0, k["cx"]], [0.0, k["fy"], k["cy"]], [0.0, 0.0, 1.0]])


def _size(camera: dict) -> tuple[int, int]:
    return int(camera["height"]), int(camera["width"])


def _source_cameras(camera: str, color_size, info: dict | None = None):
    """The source cameras of a ``--depth-camera``, as a 4-tuple.

    ``(depth intrinsics, the (H, W) they are given at, colour intrinsics at color_size,
    color_from_depth)``; the first two are None where the depth camera is the colour one.
    """
    if camera == "kinect":
        color = scale_intrinsics(COLOR_INTRINSICS, _KINECT_SIZE, color_size)
        return DEPTH_INTRINSICS, _KINECT_SIZE, color, np.array(COLOR_FROM_DEPTH)
    if camera == "synth":  # hgloc.synth.render.intrinsics_matrix: 585 scaled by W/640, H/480
        sy, sx = color_size[0] / _KINECT_SIZE[0], color_size[1] / _KINECT_SIZE[1]
        k = KINECT_INTRINSICS
        color = {"fx": k["fx"] * sx, "fy": k["fy"] * sy, "cx": k["cx"] * sx, "cy": k["cy"] * sy}
        return None, None, color, np.eye(4)
    if camera == INFO_CAMERA:
        if info is None:
            raise ValueError("the 12scenes depth camera needs the room's info.txt cameras (info)")
        _check_info_size(info, "color", color_size, ("m_colorWidth", "m_colorHeight"))
        color = scale_intrinsics(info["color"], _size(info["color"]), color_size)
        return info["depth"], _size(info["depth"]), color, info_color_from_depth(info)
    raise ValueError(f"depth camera must be one of {DEPTH_CAMERAS}, got {camera!r}")


def _check_info_size(info: dict, kind: str, size, keys) -> None:
    """Refuse images whose ``(H, W)`` is not the one ``info.txt`` gives their camera at."""
    h, w = _size(info[kind])
    if tuple(size) != (h, w):
        raise DataError(
            f"info.txt: {keys[0]} x {keys[1]} is {w}x{h}, but the {kind} images are "
            f"{size[1]}x{size[0]} (width x height): its {kind} intrinsics do not describe "
            "them (they would be scaled unevenly and the depth misplaced); fix info.txt, or "
            "prepare the room without --depth"
        )


def _info_key(camera: str, info: dict | None) -> str | None:
    """``info`` as a hashable key of the cache (only the ``12scenes`` camera reads it)."""
    return json.dumps(info, sort_keys=True) if camera == INFO_CAMERA and info is not None else None


@functools.lru_cache(maxsize=8)
def _cameras(camera: str, depth_size, color_size, shard_size, info_key: str | None):
    """The matrices of one registration: ``(K_depth, K_target, color_from_depth, target_size)``."""
    info = None if info_key is None else json.loads(info_key)
    k_depth, k_size, k_color, color_from_depth = _source_cameras(camera, color_size, info)
    # The depth camera: its own at the depth map's real size, or the colour camera itself.
    if camera == INFO_CAMERA:
        keys = ("m_depthWidth", "m_depthHeight")
        _check_info_size(info, "depth", depth_size, keys)
    if k_depth is None:
        k_depth = scale_intrinsics(k_color, color_size, depth_size)
    else:
        k_depth = scale_intrinsics(k_depth, k_size, depth_size)
    upscale = shard_size[0] > color_size[0] or shard_size[1] > color_size[1]
    target = tuple(color_size) if upscale else tuple(shard_size)
    k_target = scale_intrinsics(k_color, color_size, target)
    T = torch.from_numpy(color_from_depth).float()[None]
    return _matrix(k_depth)[None], _matrix(k_target)[None], T, target


def register_to_shard(
    depth_u16: np.ndarray, camera: str, color_size, shard_size, info: dict | None = None
) -> np.ndarray:
    """Return one frame's depth in the colour camera at ``shard_size``, uint16 mm, 0 = none.

    Args:
        depth_u16: the raw ``(H_d, W_d)`` depth map, millimetres, ``0`` and ``65535`` invalid.
        camera: a :data:`DEPTH_CAMERAS` value.
        color_size: ``(H, W)`` of the frame's colour image.
        shard_size: ``(h, w)`` of the stored image.
        info: with ``camera="12scenes"``: the room's cameras
            (:func:`~hgloc.data.readers.twelvescenes.layout.parse_info`); read by no other.

    Raises:
        DataError: ``12scenes`` with extrinsics that are not the identity, or colour or
            depth images of another size than ``info.txt`` gives.
    """
    K_depth, K_target, color_from_depth, target = _cameras(
        camera,
        tuple(depth_u16.shape),
        tuple(color_size),
        tuple(shard_size),
        _info_key(camera, info),
    )
    mm = torch.from_numpy(depth_u16.astype(np.float32))
    metres = torch.where(mm >= 65535, 0.0, mm / 1000.0)[None, None]
    z = register_depth(metres, K_depth, K_target, color_from_depth, target)
    if target != tuple(shard_size):
        z = F.interpolate(z, size=tuple(shard_size), mode="nearest-exact")
    return torch.round(z[0, 0] * 1000).clamp(0, 65534).numpy().astype(np.uint16)


def manifest_block(camera: str, color_size, shard_size, info: dict | None = None) -> dict:
    """The manifest's ``depth`` entry of a scene prepared with depth (docs/data-format.md).

    The entry's ``intrinsics`` are the colour camera's at the shard size ``[h, w]``; its
    ``label_from_color`` is the colour camera in the frame of the camera the stored poses
    describe (what :func:`hgloc.views.moved_label` takes).

    Args:
        camera: the depth camera used, a :data:`DEPTH_CAMERAS` value.
        color_size: ``(H, W)`` of the scene's colour images, pixels.
        shard_size: ``(h, w)`` of the stored images, pixels.
        info: with ``camera="12scenes"``: the room's cameras, as for
            :func:`register_to_shard`; read by no other.
    """
    _, _, k_color, color_from_depth = _source_cameras(camera, color_size, info)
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
