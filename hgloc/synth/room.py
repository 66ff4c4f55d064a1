"""The synthetic room: geometry, faces and their procedural textures (one atlas).

The scene (fixed, independent of any seed) is a 4 x 3 x 2.6 m room in a z-up world frame with
the floor at ``z = 0`` and the room centred on the origin: ``x in [-2, 2]``, ``y in [-1.5, 1.5]``.
It holds a table with a cube on it, a pillar, a crate, a cabinet and a small box, all
axis-aligned boxes. Every face carries its own procedural texture (distinct colours, large
patterns, posters, smooth noise and a colour gradient across the face, so that a CNN can
localise from a 64-128 px image); :mod:`hgloc.synth.render` shades it.
"""

from __future__ import annotations

import colorsys
import functools
import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

__all__ = [
    "DEFAULT_ROOM",
    "MAX_ATLAS_TEXELS",
    "OBJECT_BOXES",
    "ROOM_BOUNDS",
    "Room",
    "scene_tables",
    "texels_per_m",
]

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


def _box_tuple(box) -> tuple[tuple[float, ...], tuple[float, ...]]:
    return tuple(float(v) for v in box[0]), tuple(float(v) for v in box[1])


@dataclass(frozen=True)
class Room:
    """A room to render: interior bounds and the object boxes in it (world frame, z up).

    The default (:data:`DEFAULT_ROOM`) is the fixed room of :data:`ROOM_BOUNDS` and
    :data:`OBJECT_BOXES`; :meth:`resized` and :meth:`clear_of` make the room that
    ``hgloc synth --trajectory`` fits around recorded cameras. Every box keeps the style of
    the default object it came from (``looks[m]`` indexes :data:`OBJECT_BOXES`), so a bigger
    room has walls and furniture of the same colours and patterns, further apart.

    Attributes:
        bounds: ``((x, y, z)_min, (x, y, z)_max)`` of the interior, metres.
        boxes: ``((lo), (hi))`` corners per object box.
        looks: per box, the index of the default object whose texture it wears.
    """

    bounds: tuple[tuple[float, ...], tuple[float, ...]]
    boxes: tuple[tuple[tuple[float, ...], tuple[float, ...]], ...]
    looks: tuple[int, ...]

    def resized(self, bounds) -> Room:
        """Return this room with new ``bounds``, its objects moved and stretched with it.

        Horizontal box coordinates scale with the room about its centre (a cabinet against a
        wall stays against it, the table stays in the middle); heights stay, except that a
        box reaching the ceiling (the pillar) reaches the new one.

        Args:
            bounds: ``((x, y, z)_min, (x, y, z)_max)`` of the new interior, metres, each side
                positive.

        Raises:
            ValueError: bounds of another shape, or an empty or inverted side.
        """
        lo, hi = np.asarray(self.bounds[0]), np.asarray(self.bounds[1])
        new_lo, new_hi = (np.asarray(b, dtype=np.float64) for b in bounds)
        if new_lo.shape != (3,) or new_hi.shape != (3,) or not (new_hi - new_lo > 0).all():
            raise ValueError(f"room bounds must be ((x, y, z)_min, (x, y, z)_max), got {bounds}")
        scale = (new_hi - new_lo) / (hi - lo)
        boxes = []
        for box_lo, box_hi in self.boxes:
            b = np.array([box_lo, box_hi], dtype=np.float64)
            b[:, :2] = new_lo[:2] + (b[:, :2] - lo[:2]) * scale[:2]
            b[:, 2] = new_lo[2] + (b[:, 2] - lo[2])
            if box_hi[2] >= hi[2]:
                b[1, 2] = new_hi[2]
            boxes.append(_box_tuple(b))
        return Room(_box_tuple((new_lo, new_hi)), tuple(boxes), self.looks)

    def clear_of(self, points, clearance: float) -> Room:
        """Return this room without the boxes that come within ``clearance`` of any point.

        Args:
            points: ``(N, 3)`` positions (camera centres) in the room's frame.
            clearance: metres.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        keep = []
        for m, (box_lo, box_hi) in enumerate(self.boxes):
            gap = np.maximum(np.asarray(box_lo) - p, 0) + np.maximum(p - np.asarray(box_hi), 0)
            if len(p) == 0 or np.linalg.norm(gap, axis=1).min() > clearance:
                keep.append(m)
        return Room(
            self.bounds, tuple(self.boxes[m] for m in keep), tuple(self.looks[m] for m in keep)
        )


#: The fixed room of :data:`ROOM_BOUNDS` and :data:`OBJECT_BOXES` (the demo's and the tests').
DEFAULT_ROOM = Room(
    _box_tuple(ROOM_BOUNDS),
    tuple(_box_tuple(b) for b in OBJECT_BOXES),
    tuple(range(len(OBJECT_BOXES))),
)

# Textures are sampled from one atlas at this density; 128 texels/m keeps the atlas ~15 MB
# while staying sharper than the 64-128 px images the networks see.
_TEXELS_PER_M = 128
_ATLAS_WIDTH = 2048
#: Most texels of a room's atlas (2048 x 2048, ~50 MB as float32 RGB). A room too large for
#: 128 texels/m within it (or with a face wider than the atlas) gets a lower density, the
#: same on every face, so any room a path needs renders with bounded memory; the default
#: room (~1.2 M texels) keeps 128.
MAX_ATLAS_TEXELS = _ATLAS_WIDTH * _ATLAS_WIDTH
# The scene's look is fixed: its textures come from this seed, never from synth_scene's seed.
_SCENE_SEED = 7


# Texture axes per face normal axis: walls keep z as their vertical texture axis.
_FACE_AXES = {0: (1, 2), 1: (0, 2), 2: (0, 1)}


def _rgb(h: float, s: float, v: float) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(h % 1.0, s, v), dtype=np.float32)


def _faces(room: Room) -> list[dict]:
    """Return every face of the scene: room faces first (ids 0-5), then 6 per object box."""
    faces = []
    boxes = [("room", room.bounds)] + [(f"box{m}", b) for m, b in enumerate(room.boxes)]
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
    # No finer than the texels: a huge face's lattice would otherwise outgrow memory.
    gh = max(2, min(math.ceil(size_m[1] / cell_m) + 1, shape[0]))
    gw = max(2, min(math.ceil(size_m[0] / cell_m) + 1, shape[1]))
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


def texels_per_m(faces: list[dict]) -> float:
    """Return the atlas density of a room's faces, texels per metre: 128, or lower if too big.

    Lower for a room whose faces would need more than :data:`MAX_ATLAS_TEXELS` or one wider
    than the atlas.

    Args:
        faces: the room's faces, each a dict with its ``size`` ``(width, height)`` in metres.
    """
    area = sum(f["size"][0] * f["size"][1] for f in faces)
    widest = max(f["size"][0] for f in faces)
    fits = min(math.sqrt(MAX_ATLAS_TEXELS / max(area, 1e-9)), _ATLAS_WIDTH / max(widest, 1e-9))
    return float(_TEXELS_PER_M) if fits >= _TEXELS_PER_M else fits


@functools.lru_cache(maxsize=2)
def _scene(room: Room) -> dict[str, torch.Tensor]:
    """Return the scene's face tables and texture atlas (built once per room, read-only)."""
    faces = _faces(room)
    gen = torch.Generator().manual_seed(_SCENE_SEED)
    styles = _ROOM_STYLES + [_BOX_STYLES[m] for m in room.looks for _ in range(6)]
    density = texels_per_m(faces)
    shapes = [
        (max(4, round(f["size"][1] * density)), max(4, round(f["size"][0] * density)))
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
        "room": torch.tensor(room.bounds, dtype=torch.float32),
        "boxes": torch.tensor(room.boxes, dtype=torch.float32).reshape(-1, 2, 3),
        "boxes64": torch.tensor(room.boxes, dtype=torch.float64).reshape(-1, 2, 3),
        "table": torch.tensor(table, dtype=torch.float32),
        "atlas": atlas[None],
    }


def scene_tables(room: Room | None = None) -> dict[str, torch.Tensor]:
    """Return the face tables and texture atlas of ``room`` (default: :data:`DEFAULT_ROOM`).

    Cached per room; read-only.

    Args:
        room: the room to render, or None for the default room.
    """
    return _scene(DEFAULT_ROOM if room is None else room)
