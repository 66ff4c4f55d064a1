"""Synthetic 7-Scenes-style data: a small textured room rendered along hand-held trajectories.

:func:`synth_scene` writes a scene in exactly the layout of Microsoft 7-Scenes (see
:mod:`hgloc.data.sevenscenes`), either as folders::

    OUT/<scene>/TrainSplit.txt, TestSplit.txt          "sequenceN" lines, CRLF
    OUT/<scene>/seq-XX/frame-XXXXXX.color.png          RGB 8-bit
    OUT/<scene>/seq-XX/frame-XXXXXX.depth.png          16-bit z-depth in millimetres, 65535 invalid
    OUT/<scene>/seq-XX/frame-XXXXXX.pose.txt           4x4 world_from_cam (camera-to-world)

or as the official archives: ``OUT/<scene>.zip`` holding ``<scene>/TrainSplit.txt``,
``<scene>/TestSplit.txt`` and one ``<scene>/seq-XX.zip`` per sequence whose members are
``seq-XX/frame-XXXXXX.*``.

The scene (fixed, independent of ``seed``) is a 4 x 3 x 2.6 m room in a z-up world frame with
the floor at ``z = 0`` and the room centred on the origin: ``x in [-2, 2]``, ``y in [-1.5, 1.5]``.
It holds a table with a cube on it, a pillar, a crate, a cabinet and a small box, all
axis-aligned boxes. Every face carries its own procedural texture (distinct colours, large
patterns, posters, smooth noise and a colour gradient across the face, so that a CNN can
localise from a 64-128 px image) under Lambertian shading from a directional and a point light
(no shadows).

The camera is the Kinect-like pinhole of 7-Scenes (``fx = fy = 585``, ``cx, cy = 320, 240`` at
640 x 480; scaled with the image size) with OpenCV axes: x right, y down, z forward. Pixel
``(u, v)`` with integer coordinates is the centre of a pixel (OpenCV convention), so a pixel
back-projects to ``depth * K^-1 [u, v, 1]``. Rendering is vectorised ray casting (slab method)
of all pixels of a frame at once with torch; the only randomness is the trajectories, drawn from
one ``numpy.random.Generator`` per sequence seeded from ``(seed, seq)``.
"""

from __future__ import annotations

import colorsys
import functools
import io
import math
import os
import shutil
import zipfile
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from kornia.geometry import create_meshgrid
from kornia.geometry.camera import unproject_points
from tqdm import tqdm

from hgloc.data.sevenscenes import (
    KINECT_INTRINSICS,
    format_pose,
    format_split,
    frame_stem,
    sequence_dirname,
)
from hgloc.geometry import as_tensor

__all__ = [
    "DEFAULT_FRAMES",
    "INVALID_DEPTH",
    "MAX_DEPTH_M",
    "MIN_DEPTH_M",
    "OBJECT_BOXES",
    "ROOM_BOUNDS",
    "intrinsics_matrix",
    "render_frames",
    "synth_scene",
    "trajectory",
]

#: Frames per sequence written by :func:`synth_scene` unless told otherwise.
DEFAULT_FRAMES = 100

#: Room interior ``[[x, y, z]_min, [x, y, z]_max]`` in metres (world frame, z up, floor z = 0).
ROOM_BOUNDS = np.array([[-2.0, -1.5, 0.0], [2.0, 1.5, 2.6]])

#: Objects in the room as axis-aligned boxes ``(B, 2, 3)``: ``[lo, hi]`` corners in metres.
OBJECT_BOXES = np.array(
    [
        [[-0.45, -0.30, 0.70], [0.45, 0.30, 0.76]],  # table top
        [[-0.42, -0.26, 0.00], [-0.36, 0.26, 0.70]],  # table end panel (-x)
        [[0.36, -0.26, 0.00], [0.42, 0.26, 0.70]],  # table end panel (+x)
        [[0.08, -0.22, 0.76], [0.28, -0.02, 0.96]],  # cube on the table, off-centre
        [[-1.75, 0.85, 0.00], [-1.45, 1.15, 2.60]],  # pillar, floor to ceiling
        [[1.30, 0.80, 0.00], [1.90, 1.40, 0.60]],  # crate in the +x+y corner
        [[-0.70, -1.50, 0.00], [0.40, -1.22, 1.10]],  # cabinet against the -y wall
        [[1.35, -1.40, 0.00], [1.85, -0.95, 0.38]],  # small box in the +x-y corner
    ]
)

#: Depth beyond this range (metres) is stored as :data:`INVALID_DEPTH`, like a Kinect's.
MAX_DEPTH_M = 4.0
#: Depth below this range (metres) is stored as :data:`INVALID_DEPTH`.
MIN_DEPTH_M = 0.4
#: The value of invalid depth pixels, as in the real 7-Scenes depth maps.
INVALID_DEPTH = 65535

# Textures are sampled from one atlas at this density; 128 texels/m keeps the atlas ~15 MB
# while staying sharper than the 64-128 px images the networks see.
_TEXELS_PER_M = 128
_ATLAS_WIDTH = 2048
# The scene's look is fixed: its textures come from this seed, never from synth_scene's seed.
_SCENE_SEED = 7
# A fixed timestamp keeps archives byte-identical between runs.
_ZIP_DATE = (2017, 10, 22, 0, 0, 0)
_CHUNK = 2  # frames rendered per step before their PNG encoding is queued
_PNG_LEVEL = 1  # zlib level: ~4x faster to encode than 6, files ~30% larger


# --------------------------------------------------------------------------------------------
# Scene description: faces, their frames and their textures
# --------------------------------------------------------------------------------------------

# Texture axes per face normal axis: walls keep z as their vertical texture axis.
_FACE_AXES = {0: (1, 2), 1: (0, 2), 2: (0, 1)}


def _rgb(h: float, s: float, v: float) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(h % 1.0, s, v), dtype=np.float32)


def _faces() -> list[dict]:
    """Return every face of the scene: room faces first (ids 0-5), then 6 per object box."""
    faces = []
    boxes = [("room", ROOM_BOUNDS)] + [(f"box{m}", b) for m, b in enumerate(OBJECT_BOXES)]
    for owner, (lo, hi) in boxes:
        for k in range(3):
            for side in (0, 1):
                i, j = _FACE_AXES[k]
                outward = 1.0 if side == 1 else -1.0
                # Room faces are seen from inside, object faces from outside.
                normal = np.zeros(3)
                normal[k] = -outward if owner == "room" else outward
                faces.append(
                    {
                        "owner": owner,
                        "axis": k,
                        "side": side,
                        "uv_axes": (i, j),
                        "origin": (lo[i], lo[j]),
                        "size": (hi[i] - lo[i], hi[j] - lo[j]),
                        "normal": normal,
                    }
                )
    return faces


def _value_noise(gen: torch.Generator, shape: tuple[int, int], size_m, cell_m: float):
    """Return smooth noise in [-1, 1] of ``shape`` from a random lattice with ``cell_m`` spacing."""
    gh = max(2, math.ceil(size_m[1] / cell_m) + 1)
    gw = max(2, math.ceil(size_m[0] / cell_m) + 1)
    lattice = torch.rand(1, 1, gh, gw, generator=gen) * 2 - 1
    return F.interpolate(lattice, size=shape, mode="bicubic", align_corners=True)[0, 0]


def _pattern(kind: str, a: torch.Tensor, b: torch.Tensor, scale: float) -> torch.Tensor:
    """Return a large-scale two-tone pattern in {0, 1}-ish over face coordinates in metres."""
    if kind == "checker":
        return ((torch.floor(a / scale) + torch.floor(b / scale)) % 2).float()
    if kind == "vstripes":
        return (torch.floor(a / scale) % 2).float()
    if kind == "hstripes":
        return (torch.floor(b / scale) % 2).float()
    if kind == "diagonal":
        return (torch.floor((a + b) / scale) % 2).float()
    if kind == "dots":
        da = a / scale - torch.floor(a / scale) - 0.5
        db = b / scale - torch.floor(b / scale) - 0.5
        return ((da * da + db * db) < 0.09).float()
    if kind == "rings":
        r = torch.sqrt((a - a.mean()) ** 2 + (b - b.mean()) ** 2)
        return (torch.floor(r / scale) % 2).float()
    if kind == "grid":
        fa, fb = a / scale - torch.floor(a / scale), b / scale - torch.floor(b / scale)
        return ((fa < 0.08) | (fb < 0.08)).float()
    raise ValueError(f"unknown pattern {kind!r}")


# Hand-picked looks for the room's faces, in _faces() order: (x-lo, x-hi, y-lo, y-hi, floor,
# ceiling). Distinct hues per wall and posters make every view direction unambiguous.
_ROOM_STYLES = [
    {"hue": 0.00, "pattern": "vstripes", "scale": 0.30, "posters": 3},  # x = -2: red
    {"hue": 0.33, "pattern": "diagonal", "scale": 0.35, "posters": 2},  # x = +2: green
    {"hue": 0.60, "pattern": "hstripes", "scale": 0.25, "posters": 3},  # y = -1.5: blue
    {"hue": 0.13, "pattern": "dots", "scale": 0.40, "posters": 2},  # y = +1.5: yellow
    {"hue": 0.07, "pattern": "checker", "scale": 0.50, "posters": 1},  # floor: wood / rug
    {"hue": 0.55, "pattern": "grid", "scale": 0.60, "posters": 0},  # ceiling: panels
]
_BOX_STYLES = [
    {"hue": 0.08, "pattern": "hstripes", "scale": 0.05, "sat": 0.65},  # table top: wood
    {"hue": 0.05, "pattern": "vstripes", "scale": 0.08, "sat": 0.5},  # table panel
    {"hue": 0.05, "pattern": "vstripes", "scale": 0.08, "sat": 0.5},  # table panel
    {"hue": 0.85, "pattern": "checker", "scale": 0.07, "sat": 0.8},  # cube: magenta
    {"hue": 0.50, "pattern": "hstripes", "scale": 0.30, "sat": 0.6},  # pillar: cyan bands
    {"hue": 0.09, "pattern": "grid", "scale": 0.15, "sat": 0.85},  # crate: orange planks
    {"hue": 0.45, "pattern": "grid", "scale": 0.27, "sat": 0.7},  # cabinet: teal drawers
    {"hue": 0.75, "pattern": "dots", "scale": 0.12, "sat": 0.7},  # small box: purple
]


def _face_texture(face: dict, style: dict, shape, gen: torch.Generator) -> torch.Tensor:
    """Return the albedo ``(3, h, w)`` in [0, 1] of one face, from its style and ``gen``."""
    h, w = shape
    size = face["size"]
    a = ((torch.arange(w) + 0.5) / w * size[0]).expand(h, w)
    b = ((torch.arange(h) + 0.5) / h * size[1])[:, None].expand(h, w)
    sat = style.get("sat", 0.55)
    hue = style["hue"] + 0.015 * (face["axis"] * 2 + face["side"]) * (face["owner"] != "room")
    c1 = torch.from_numpy(_rgb(hue, sat, 0.85))
    c2 = torch.from_numpy(_rgb(hue + 0.06, sat * 0.6, 0.45))
    pat = _pattern(style["pattern"], a, b, style["scale"])
    albedo = c1[:, None, None] * (1 - pat) + c2[:, None, None] * pat
    # A hue drift across each face tells one end of a wall from the other.
    drift = torch.from_numpy(_rgb(hue + 0.5, 0.8, 1.0) - 0.5)
    albedo = albedo + 0.25 * drift[:, None, None] * (a / size[0] - 0.5)
    albedo = albedo * (0.85 + 0.3 * b / size[1])
    for _ in range(style.get("posters", 0)):
        albedo = _add_poster(albedo, a, b, size, gen)
    noise = 0.6 * _value_noise(gen, shape, size, 0.35) + 0.4 * _value_noise(gen, shape, size, 0.06)
    albedo = albedo * (1 + 0.18 * noise)
    if face["owner"] != "room":
        # Dark edges make object outlines visible even when faces share a shade.
        edge = torch.minimum(torch.minimum(a, size[0] - a), torch.minimum(b, size[1] - b))
        albedo = albedo * torch.where(edge < 0.015, 0.35, 1.0)
    return albedo.clamp(0, 1)


def _add_poster(albedo, a, b, size, gen: torch.Generator) -> torch.Tensor:
    """Paint a framed rectangle with its own colour and rings/checker pattern: a landmark."""
    u = torch.rand(6, generator=gen).tolist()
    pw, ph = min(0.4 + 0.6 * u[0], 0.6 * size[0]), min(0.4 + 0.5 * u[1], 0.6 * size[1])
    a0 = 0.1 * size[0] + u[2] * (0.8 * size[0] - pw)
    b0 = 0.15 * size[1] + u[3] * (0.7 * size[1] - ph)
    inside = (a >= a0) & (a < a0 + pw) & (b >= b0) & (b < b0 + ph)
    frame = inside & ~(
        (a >= a0 + 0.03) & (a < a0 + pw - 0.03) & (b >= b0 + 0.03) & (b < b0 + ph - 0.03)
    )
    kind = "rings" if u[4] < 0.5 else "checker"
    pat = _pattern(kind, a - a0, b - b0, 0.06 + 0.06 * u[5])
    c1 = torch.from_numpy(_rgb(u[4] * 3.7, 0.9, 0.95))
    c2 = torch.from_numpy(_rgb(u[4] * 3.7 + 0.4, 0.7, 0.3))
    art = c1[:, None, None] * (1 - pat) + c2[:, None, None] * pat
    art = torch.where(frame, torch.tensor(0.08), art)
    return torch.where(inside, art, albedo)


@functools.lru_cache(maxsize=1)
def _scene() -> dict[str, torch.Tensor]:
    """Return the scene's face tables and texture atlas (built once per process, read-only)."""
    faces = _faces()
    gen = torch.Generator().manual_seed(_SCENE_SEED)
    styles = _ROOM_STYLES + [s for s in _BOX_STYLES for _ in range(6)]
    shapes = [
        (max(4, round(f["size"][1] * _TEXELS_PER_M)), max(4, round(f["size"][0] * _TEXELS_PER_M)))
        for f in faces
    ]
    # Shelf packing: faces left to right in rows; one atlas serves one grid_sample per frame.
    rects, x, y, row_h = [], 0, 0, 0
    for h, w in shapes:
        if x + w > _ATLAS_WIDTH:
            x, y, row_h = 0, y + row_h, 0
        rects.append((x, y, w, h))
        x, row_h = x + w, max(row_h, h)
    atlas = torch.zeros(3, y + row_h, _ATLAS_WIDTH)
    for face, style, shape, (x0, y0, w, h) in zip(faces, styles, shapes, rects):
        atlas[:, y0 : y0 + h, x0 : x0 + w] = _face_texture(face, style, shape, gen)
    # Per face: texture axes, texels per metre and offset along them, tile rect, normal.
    table = []
    for f, (x0, y0, w, h) in zip(faces, rects):
        scale = (w / f["size"][0], h / f["size"][1])
        offset = (-f["origin"][0] * scale[0], -f["origin"][1] * scale[1])
        table.append([*f["uv_axes"], *scale, *offset, x0, y0, w, h, *f["normal"]])
    return {
        "room": torch.tensor(ROOM_BOUNDS, dtype=torch.float32),
        "boxes": torch.tensor(OBJECT_BOXES, dtype=torch.float32),
        "table": torch.tensor(table, dtype=torch.float32),
        "atlas": atlas[None],
    }


# --------------------------------------------------------------------------------------------
# Camera and rendering
# --------------------------------------------------------------------------------------------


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


def _box_rects(world_from_cam: torch.Tensor, K: torch.Tensor, height: int, width: int):
    """Return ``(m, v0, v1, u0, u1)`` per object box: a pixel rectangle holding its image.

    Boxes wholly behind the camera are left out; a box straddling the image plane gets the
    whole image. Ray casting then tests each box only inside its rectangle, which saves most
    of the work since objects cover a small part of most frames.
    """
    R, origin = world_from_cam[:3, :3].double(), world_from_cam[:3, 3].double()
    boxes = torch.from_numpy(OBJECT_BOXES)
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
        scene: :func:`_scene` tables.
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
    rects = _box_rects(world_from_cam, K, *rays_cam.shape[:2])
    depth, face = _hit(origin, dirs, scene, rects)
    depth, face, dirs = depth.reshape(-1), face.reshape(-1), dirs.reshape(-1, 3)
    points = origin + depth[:, None] * dirs
    return _shade(points, face, scene), depth


def render_frames(
    world_from_cam, image_size: tuple[int, int] = (480, 640), intrinsics=None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Return colour and depth images of the synthetic room seen from cameras.

    Args:
        world_from_cam: camera-to-world poses ``(N, 4, 4)`` (or one ``(4, 4)``), OpenCV camera
            axes (x right, y down, z forward), metres; cameras must be inside the room.
        image_size: ``(H, W)`` in pixels.
        intrinsics: see :func:`intrinsics_matrix` (default: Kinect, scaled to ``image_size``).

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
    height, width = _check_image_size(image_size)
    K = intrinsics_matrix((height, width), intrinsics)
    rays = _camera_rays(K, height, width)
    scene = _scene()
    rgb = torch.empty(len(T), 3, height, width, dtype=torch.uint8)
    depth_mm = torch.empty(len(T), height, width, dtype=torch.uint16)
    for n, pose in enumerate(T.float()):
        color, z = _render_one(pose, rays, K, scene)
        rgb[n] = (color * 255 + 0.5).to(torch.uint8).reshape(3, height, width)
        valid = (z >= MIN_DEPTH_M) & (z <= MAX_DEPTH_M)
        mm = torch.where(valid, torch.round(z * 1000), torch.full_like(z, INVALID_DEPTH))
        depth_mm[n] = mm.to(torch.int32).to(torch.uint16).reshape(height, width)
    return rgb, depth_mm


# --------------------------------------------------------------------------------------------
# Trajectories
# --------------------------------------------------------------------------------------------


def _camera_rotations(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Return rotations ``(N, 3, 3)`` whose columns are camera x (right), y (down), z (forward).

    ``yaw`` turns the forward axis about world z (0 looks along +x), ``pitch`` lifts it (up is
    positive) and ``roll`` turns the camera about it; all radians ``(N,)``.
    """
    cp = np.cos(pitch)
    fwd = np.stack([cp * np.cos(yaw), cp * np.sin(yaw), np.sin(pitch)], axis=-1)
    # Level right axis: horizontal, perpendicular to the heading (fwd x up, normalised).
    right = np.stack([np.sin(yaw), -np.cos(yaw), np.zeros_like(yaw)], axis=-1)
    down = np.cross(fwd, right)
    c, s = np.cos(roll)[:, None], np.sin(roll)[:, None]
    right, down = c * right + s * down, c * down - s * right
    return np.stack([right, down, fwd], axis=-1)


def trajectory(seq: int, frames: int = DEFAULT_FRAMES, seed: int = 0) -> torch.Tensor:
    """Return a smooth hand-held-like camera path in the room: ``world_from_cam`` ``(N, 4, 4)``.

    The camera circles the table once (give or take 20%) on a wobbly ellipse (x radius
    1.05-1.35 m, y radius 0.6-0.8 m, height 1.1-1.6 m), always at least ~0.4 m from walls and
    objects, facing the middle of the room (the table) and looking around it by up to ~55
    degrees of yaw, ~15 degrees of pitch and ~12 degrees of roll. Every quantity is a sum of low-frequency
    sinusoids with random amplitudes and phases drawn from ``numpy.random.default_rng((seed,
    seq))``, so sequences differ from each other (test paths pass near, not on, training paths)
    and the same ``(seq, frames, seed)`` always gives the same float64 poses.

    Args:
        seq: sequence number (>= 1).
        frames: number of poses ``N`` (>= 1).
        seed: random seed.
    """
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    rng = np.random.default_rng((seed, seq))
    s = np.linspace(0.0, 1.0, frames)

    def wave(amp: float) -> np.ndarray:
        # Two to three cycles at most per sequence: smooth like a hand-held walk.
        out = np.zeros_like(s)
        for _ in range(2):
            freq, phase = rng.uniform(0.5, 2.5), rng.uniform(0, 2 * np.pi)
            out += rng.uniform(0.5, 1.0) * amp / 2 * np.sin(2 * np.pi * freq * s + phase)
        return out

    sweep = rng.choice([-1.0, 1.0]) * rng.uniform(0.8, 1.2) * 2 * np.pi
    theta = rng.uniform(0, 2 * np.pi) + sweep * s + wave(0.3)
    rx, ry = rng.uniform(1.05, 1.35) + wave(0.08), rng.uniform(0.6, 0.8) + wave(0.06)
    height = rng.uniform(1.2, 1.45) + wave(0.15)
    centre = np.stack([rx * np.cos(theta), ry * np.sin(theta), height], axis=-1)
    # Face the middle of the room (the table), then look around it: offsets instead of a
    # wandering look-at target, which would flip the view when it passes near the camera.
    to_middle = np.array([0.0, 0.0, 1.0]) - centre
    yaw = np.arctan2(to_middle[:, 1], to_middle[:, 0]) + wave(np.deg2rad(55))
    pitch = np.arctan2(to_middle[:, 2], np.hypot(to_middle[:, 0], to_middle[:, 1]))
    R = _camera_rotations(yaw, pitch + wave(np.deg2rad(15)), wave(np.deg2rad(12)))
    T = np.zeros((frames, 4, 4))
    T[:, :3, :3], T[:, :3, 3], T[:, 3, 3] = R, centre, 1.0
    return torch.from_numpy(T)


# --------------------------------------------------------------------------------------------
# Writing the 7-Scenes layout
# --------------------------------------------------------------------------------------------


def _check_image_size(image_size) -> tuple[int, int]:
    try:
        height, width = (int(v) for v in image_size)
    except (TypeError, ValueError):
        raise ValueError(f"image_size must be (H, W), got {image_size!r}") from None
    if height < 1 or width < 1:
        raise ValueError(f"image_size must be positive, got {image_size!r}")
    return height, width


def _check_seqs(seqs: Iterable[int], name: str) -> list[int]:
    seqs = list(seqs)
    if not seqs:
        raise ValueError(f"{name} must list at least one sequence")
    if any(isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 1 for s in seqs):
        raise ValueError(f"{name} must be positive integers, got {seqs}")
    if len(set(seqs)) != len(seqs):
        raise ValueError(f"{name} lists a sequence twice: {seqs}")
    return [int(s) for s in seqs]


def _encode_frame(rgb: torch.Tensor, depth_mm: torch.Tensor, pose: torch.Tensor):
    """Return the bytes of one frame's ``(color.png, depth.png, pose.txt)``."""
    from PIL import Image
    from torchvision.io import encode_png

    color = encode_png(rgb, compression_level=_PNG_LEVEL).numpy().tobytes()
    buf = io.BytesIO()
    # PIL maps uint16 arrays to mode "I;16", which it writes as a 16-bit greyscale PNG.
    Image.fromarray(depth_mm.numpy()).save(buf, format="PNG", compress_level=_PNG_LEVEL)
    return color, buf.getvalue(), format_pose(pose.numpy()).encode("ascii")


def _sequence_files(
    seq: int, frames: int, seed: int, image_size, K: torch.Tensor, pool, bar
) -> Iterator[tuple[str, bytes]]:
    """Yield ``(file name, bytes)`` of a sequence's frames in order, rendering as it goes."""
    poses = trajectory(seq, frames, seed)
    pending: deque = deque()

    def drain(keep: int) -> Iterator[tuple[str, bytes]]:
        while len(pending) > keep:
            index, job = pending.popleft()
            stem = frame_stem(index)
            color, depth, pose = job.result()
            yield f"{stem}.color.png", color
            yield f"{stem}.depth.png", depth
            yield f"{stem}.pose.txt", pose
            bar.update(1)

    for start in range(0, frames, _CHUNK):
        chunk = poses[start : start + _CHUNK]
        rgb, depth = render_frames(chunk, image_size, K)
        # PNG encoding runs on the pool (zlib releases the GIL) while the next chunk renders.
        for i, args in enumerate(zip(rgb, depth, chunk)):
            pending.append((start + i, pool.submit(_encode_frame, *args)))
        yield from drain(keep=2 * _CHUNK)
    yield from drain(keep=0)


def _zip_info(name: str, compress: int = zipfile.ZIP_STORED) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
    info.compress_type = compress
    is_dir = name.endswith("/")
    info.external_attr = ((0o40755 if is_dir else 0o100644) << 16) | (0x10 if is_dir else 0)
    return info


def _zip_add(archive: zipfile.ZipFile, name: str, data: bytes = b"") -> None:
    # PNGs and nested zips are already compressed; deflating them again only costs time.
    stored = name.endswith((".png", ".zip", "/"))
    archive.writestr(_zip_info(name, zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED), data)


def _write_zip(target: Path, scene: str, splits, write_sequence) -> None:
    """Write the official archive layout to ``target`` (``<scene>.zip``) atomically."""
    partial = target.with_name(f".{target.name}.partial-{os.getpid()}")
    inner = target.with_name(f".{scene}.seq.zip.partial-{os.getpid()}")
    try:
        with zipfile.ZipFile(partial, "w") as outer:
            _zip_add(outer, f"{scene}/")
            for split_name, seqs in splits.items():
                _zip_add(outer, f"{scene}/{split_name}", format_split(seqs).encode("ascii"))
            for seq in sorted(s for seqs in splits.values() for s in seqs):
                seq_dir = sequence_dirname(seq)
                with zipfile.ZipFile(inner, "w") as archive:
                    _zip_add(archive, f"{seq_dir}/")
                    for name, data in write_sequence(seq):
                        _zip_add(archive, f"{seq_dir}/{name}", data)
                info = _zip_info(f"{scene}/{seq_dir}.zip")
                info.file_size = inner.stat().st_size  # lets zipfile pick zip64 when needed
                with open(inner, "rb") as src, outer.open(info, "w") as dst:
                    shutil.copyfileobj(src, dst, 1 << 20)
        os.replace(partial, target)
    finally:
        partial.unlink(missing_ok=True)
        inner.unlink(missing_ok=True)


def _write_folder(target: Path, scene: str, splits, write_sequence) -> None:
    """Write the extracted folder layout to ``target`` (``<scene>/``), swapped in at the end."""
    partial = target.with_name(f".{scene}.partial-{os.getpid()}")
    shutil.rmtree(partial, ignore_errors=True)
    try:
        partial.mkdir()
        for split_name, seqs in splits.items():
            (partial / split_name).write_bytes(format_split(seqs).encode("ascii"))
        for seq in sorted(s for seqs in splits.values() for s in seqs):
            seq_dir = partial / sequence_dirname(seq)
            seq_dir.mkdir()
            for name, data in write_sequence(seq):
                (seq_dir / name).write_bytes(data)
        # A directory cannot be replaced in one step: move the old one aside first.
        old = target.with_name(f".{scene}.old-{os.getpid()}")
        if target.exists():
            os.replace(target, old)
        os.replace(partial, target)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(partial, ignore_errors=True)


def synth_scene(
    out,
    scene: str = "synthroom",
    train_seqs: Sequence[int] = (1, 2),
    test_seqs: Sequence[int] = (3,),
    frames: int = DEFAULT_FRAMES,
    seed: int = 0,
    zipped: bool = False,
    image_size: tuple[int, int] = (480, 640),
    progress: bool = True,
    overwrite: bool = False,
) -> Path:
    """Render the synthetic room along trajectories and write it in the 7-Scenes layout.

    Writes ``out/<scene>/`` (``TrainSplit.txt``, ``TestSplit.txt``, ``seq-XX/frame-XXXXXX.*``)
    or, with ``zipped``, ``out/<scene>.zip`` nesting one ``<scene>/seq-XX.zip`` per sequence,
    as the official downloads do. Either appears atomically (written under a temporary name,
    then renamed). Colour is 8-bit RGB PNG, depth 16-bit PNG of z-depth in millimetres
    (:data:`INVALID_DEPTH` outside the sensor range), poses camera-to-world 4x4 text files.
    Same arguments give byte-identical files.

    Args:
        out: parent folder (created if missing).
        scene: scene name: the folder or archive name.
        train_seqs: sequence numbers listed in ``TrainSplit.txt``.
        test_seqs: sequence numbers listed in ``TestSplit.txt`` (disjoint from ``train_seqs``).
        frames: frames per sequence (>= 1).
        seed: seed of the trajectories (the room itself never changes).
        zipped: write the official archive layout instead of folders.
        image_size: ``(H, W)``; intrinsics are the Kinect's scaled from 640 x 480.
        progress: show a tqdm progress bar.
        overwrite: replace an existing ``out/<scene>`` (or ``.zip``) instead of raising.

    Returns:
        The scene folder or archive written.

    Raises:
        ValueError: bad sequence lists (empty, repeated, overlapping, not positive), frames
            < 1, bad image size or scene name.
        FileExistsError: the output exists and ``overwrite`` is false.
    """
    train, test = _check_seqs(train_seqs, "train_seqs"), _check_seqs(test_seqs, "test_seqs")
    overlap = sorted(set(train) & set(test))
    if overlap:
        raise ValueError(f"train_seqs and test_seqs overlap: sequence(s) {overlap} in both")
    if isinstance(frames, bool) or not isinstance(frames, int | np.integer) or frames < 1:
        raise ValueError(f"frames must be an integer >= 1, got {frames!r}")
    if not scene or scene in (".", "..") or any(c in scene for c in "/\\"):
        raise ValueError(f"scene must be a plain folder name, got {scene!r}")
    image_size = _check_image_size(image_size)
    out = Path(out)
    target = out / (f"{scene}.zip" if zipped else scene)
    if target.exists() and not overwrite:
        raise FileExistsError(f"{target} already exists (pass overwrite=True to replace it)")
    out.mkdir(parents=True, exist_ok=True)
    K = intrinsics_matrix(image_size)
    splits = {"TrainSplit.txt": train, "TestSplit.txt": test}
    total = (len(train) + len(test)) * int(frames)
    # One render thread plus one encoding thread fill two cores; torch's own pool on top of
    # the encoder oversubscribes them and runs several times slower on a busy machine.
    threads = torch.get_num_threads()
    torch.set_num_threads(max(1, threads - 1))
    try:
        with (
            ThreadPoolExecutor(max_workers=1) as pool,
            tqdm(total=total, disable=not progress, unit="frame", desc=f"synth {scene}") as bar,
        ):

            def write_sequence(seq: int) -> Iterator[tuple[str, bytes]]:
                return _sequence_files(seq, int(frames), seed, image_size, K, pool, bar)

            (_write_zip if zipped else _write_folder)(target, scene, splits, write_sequence)
    finally:
        torch.set_num_threads(threads)
    return target
