"""The synthetic room: its boxes, faces, patterns and the face table of the texture atlas.

The full atlas takes seconds to build; the table test builds it at a low texel density.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import torch

from hgloc.synth import room
from hgloc.synth.room import OBJECT_BOXES, ROOM_BOUNDS


def test_room_is_centred_on_the_origin_with_the_floor_at_zero():
    assert ROOM_BOUNDS.tolist() == [[-2.0, -1.5, 0.0], [2.0, 1.5, 2.6]]


def test_objects_are_proper_boxes_inside_the_room():
    assert OBJECT_BOXES.shape == (8, 2, 3)
    lo, hi = OBJECT_BOXES[:, 0], OBJECT_BOXES[:, 1]
    assert (hi > lo).all()
    assert (lo >= ROOM_BOUNDS[0] - 1e-9).all() and (hi <= ROOM_BOUNDS[1] + 1e-9).all()


def test_faces():
    faces = room._faces(room.DEFAULT_ROOM)
    assert len(faces) == 6 * (1 + len(OBJECT_BOXES))
    floor = faces[4]  # room faces first: x-lo, x-hi, y-lo, y-hi, floor, ceiling
    assert (floor["owner"], floor["axis"], floor["side"]) == ("room", 2, 0)
    assert floor["normal"].tolist() == [0.0, 0.0, 1.0]  # seen from inside: up
    assert floor["size"] == (4.0, 3.0) and floor["uv_axes"] == (0, 1)
    top = faces[6 + 5]  # box0 (the table top), z-hi face
    assert top["owner"] == "box0" and top["normal"].tolist() == [0.0, 0.0, 1.0]
    wall = faces[0]
    assert wall["normal"].tolist() == [1.0, 0.0, 0.0] and wall["uv_axes"] == (1, 2)
    for f in faces:
        assert np.abs(f["normal"]).sum() == 1.0 and min(f["size"]) > 0


@pytest.mark.parametrize(
    "kind", ["checker", "vstripes", "hstripes", "diagonal", "dots", "rings", "grid"]
)
def test_patterns_are_two_tone(kind):
    a = torch.linspace(0, 2, 50).expand(50, 50)
    b = a.T.contiguous()
    p = room._pattern(kind, a, b, 0.3)
    assert p.shape == (50, 50)
    assert set(p.unique().tolist()) == {0.0, 1.0}


def test_checker_values():
    a = torch.tensor([[0.1, 0.6], [0.1, 0.6]])
    b = torch.tensor([[0.1, 0.1], [0.6, 0.6]])
    assert room._pattern("checker", a, b, 0.5).tolist() == [[0.0, 1.0], [1.0, 0.0]]
    assert room._pattern("vstripes", a, b, 0.5).tolist() == [[0.0, 1.0], [0.0, 1.0]]
    with pytest.raises(ValueError, match="^unknown pattern 'zigzag'$"):
        room._pattern("zigzag", a, b, 0.5)


def test_value_noise_is_smooth_seeded_and_bounded():
    n1 = room._value_noise(torch.Generator().manual_seed(1), (20, 30), (3.0, 2.0), 0.5)
    n2 = room._value_noise(torch.Generator().manual_seed(1), (20, 30), (3.0, 2.0), 0.5)
    assert n1.shape == (20, 30) and torch.equal(n1, n2)
    assert n1.abs().max() <= 1.5  # bicubic may overshoot [-1, 1] slightly
    assert (n1[:, 1:] - n1[:, :-1]).abs().max() < 0.5


def test_face_texture_in_range():
    face = room._faces(room.DEFAULT_ROOM)[0]
    tex = room._face_texture(face, room._ROOM_STYLES[0], (16, 24), torch.Generator().manual_seed(0))
    assert tex.shape == (3, 16, 24) and tex.min() >= 0 and tex.max() <= 1
    assert tex.std() > 0.01  # not flat


def test_scene_table_maps_every_face_to_its_tile(monkeypatch):
    monkeypatch.setattr(room, "_TEXELS_PER_M", 8)
    tables = room._scene.__wrapped__(room.DEFAULT_ROOM)  # not the cached full-density scene
    assert torch.equal(tables["room"], torch.tensor(ROOM_BOUNDS, dtype=torch.float32))
    assert tables["boxes"].shape == (8, 2, 3)
    table, atlas = tables["table"], tables["atlas"]
    assert table.shape == (len(room._faces(room.DEFAULT_ROOM)), 13)
    assert atlas.shape[:3] == (1, 3, atlas.shape[2]) and atlas.shape[3] == room._ATLAS_WIDTH
    for row, face in zip(table.tolist(), room._faces(room.DEFAULT_ROOM)):
        i, j, su, sv, ou, ov, x0, y0, w, h = row[:10]
        assert (i, j) == face["uv_axes"]
        assert su * face["size"][0] == pytest.approx(w, rel=1e-5)
        assert sv * face["size"][1] == pytest.approx(h, rel=1e-5)
        assert ou == pytest.approx(-face["origin"][0] * su, abs=1e-4)
        assert x0 + w <= room._ATLAS_WIDTH and y0 + h <= atlas.shape[2]
        assert row[10:] == face["normal"].tolist()


def test_the_default_rooms_atlas_is_unchanged():
    # sha256 of the default room's atlas and face table before large rooms got their density.
    tables = room.scene_tables()
    assert tables["atlas"].shape == (1, 3, 1050, 2048)
    digest = hashlib.sha256(tables["atlas"].numpy().tobytes()).hexdigest()
    assert digest == "aadaa0a6be79f3d83846eae825b76a8d8b68d06914191a82582153df0905ac53"
    digest = hashlib.sha256(tables["table"].numpy().tobytes()).hexdigest()
    assert digest == "dc5bf04eb02a1d3367186cb5d13c24468044e391ae351db9f7ccba1b9b9ffa76"
    assert room.texels_per_m(room._faces(room.DEFAULT_ROOM)) == room._TEXELS_PER_M


@pytest.mark.parametrize("half", [10.0, 2500.0])
def test_a_large_room_gets_a_lower_density_and_a_bounded_atlas(half):
    big = room.DEFAULT_ROOM.resized(((-half, -2.0, 0.0), (half, 2.0, 2.6)))
    density = room.texels_per_m(room._faces(big))
    assert density < room._TEXELS_PER_M and 2 * half * density <= room._ATLAS_WIDTH + 1e-6
    atlas = room._scene.__wrapped__(big)["atlas"]
    assert atlas.shape[3] == room._ATLAS_WIDTH and atlas[0, 0].numel() <= 2 * room.MAX_ATLAS_TEXELS
