"""hgloc localize's --format names, visloc frame names, and the own-output recognisers."""

from __future__ import annotations

import json
from pathlib import PurePosixPath

import pytest

from hgloc.data.readers.posefile import write_poses
from hgloc.deploy.formats import FORMATS, is_our_output, visloc_name

RECORDS = [
    {"image": "a.png", "q": [1.0, 0.0, 0.0, 0.0], "t": [0.1, 0.2, 0.3]},
    {"image": "b.png", "q": [0.0, 1.0, 0.0, 0.0], "t": [1.0, 2.0, 3.0]},
]
FILE_FORMAT = {"jsonl": "jsonl", "csv": "csv", "poses": "txt", "colmap": "txt", "visloc": "txt"}


def test_formats_are_the_pose_file_formats_and_visloc():
    assert FORMATS == {
        "jsonl": ("jsonl", "cam_to_world"),
        "csv": ("csv", "cam_to_world"),
        "poses": ("txt", "cam_to_world"),
        "colmap": ("txt", "world_to_cam"),
        "visloc": ("txt", "world_to_cam"),
    }


@pytest.mark.parametrize(
    ("image", "name"),
    [
        ("chess/seq-03/frame-000844.color.png", "seq-03/frame-000844.color.png"),
        ("seq-03/frame-000844", "seq-03/frame-000844.color.png"),
        ("apt1/kitchen/data/frame-000178.color.jpg", "data/frame-000178.color.jpg"),
        ("data/frame-000178", "data/frame-000178.color.jpg"),
        ("photos/img_0001.jpg", "photos/img_0001.jpg"),
        ("./photos/x.png", "photos/x.png"),
    ],
)
def test_visloc_name(image, name):
    assert visloc_name(image) == name


def test_visloc_name_takes_a_path():
    assert visloc_name(PurePosixPath("/d/seq-01/frame-000002.color.png")) == (
        "seq-01/frame-000002.color.png"
    )


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_an_empty_file_is_ours(tmp_path, fmt):
    path = tmp_path / "out"
    path.write_bytes(b"")
    assert is_our_output(path, fmt) is True


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_our_own_output_is_ours(tmp_path, fmt):
    file_format, convention = FORMATS[fmt]
    path = tmp_path / "out"
    write_poses(path, RECORDS, convention=convention, format=file_format)
    assert is_our_output(path, fmt) is True


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_a_missing_file_is_not_ours(tmp_path, fmt):
    assert is_our_output(tmp_path / "nowhere", fmt) is False


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_another_formats_output_is_not_ours(tmp_path, fmt):
    """A file written in another of the three file formats is refused."""
    path = tmp_path / "out"
    for other in {"jsonl", "csv", "txt"} - {FILE_FORMAT[fmt]}:
        write_poses(path, RECORDS, format=other)
        assert is_our_output(path, fmt) is False, other


@pytest.mark.parametrize(
    "text",
    [
        "hello\n",
        "[1, 2, 3]\n",
        '{"image": "a.png", "q": [1, 0, 0, 0]}\n',  # no t
        '{"image": "a.png", "q": [1, 0, 0, 0], "t": [0, 0, 0]}\nnot json\n',
    ],
)
def test_jsonl_refuses_foreign_lines(tmp_path, text):
    path = tmp_path / "out.jsonl"
    path.write_text(text)
    assert is_our_output(path, "jsonl") is False


def test_jsonl_accepts_blank_lines_between_records(tmp_path):
    path = tmp_path / "out.jsonl"
    rec = {"image": "a.png", "q": [1, 0, 0, 0], "t": [0, 0, 0]}
    path.write_text(f"{json.dumps(rec)}\n\n  \n{json.dumps(rec)}\n")
    assert is_our_output(path, "jsonl") is True


def test_jsonl_refuses_invalid_utf8(tmp_path):
    path = tmp_path / "out.jsonl"
    path.write_bytes(b"\xff\xfe\x00garbage")
    assert is_our_output(path, "jsonl") is False


@pytest.mark.parametrize(
    ("content", "ours"),
    [
        (b"image,qw,qx,qy,qz,tx,ty,tz\n", True),
        (b"image,qw,qx,qy,qz,tx,ty,tz\r\n", True),
        (b"image,qw,qx,qy,qz,tx,ty,tz", True),
        (b"name,qw,qx,qy,qz,tx,ty,tz\n", False),
        (b"image,qw,qx,qy,qz,tx,ty\n", False),
        (b"a,b\n1,2\n", False),
        (b"\n", False),
    ],
)
def test_csv_is_recognised_by_its_header(tmp_path, content, ours):
    path = tmp_path / "out.csv"
    path.write_bytes(content)
    assert is_our_output(path, "csv") is ours


@pytest.mark.parametrize("fmt", ["poses", "colmap", "visloc"])
@pytest.mark.parametrize(
    "content",
    [
        b"some notes\n",
        b"a.png 1 0 0 0 0 0\n",
        b"a.png 1 0 0 0 0 0 0\x00\n",
        b"a.png 2 0 0 0 0 0 0\n",
    ],
)
def test_txt_refuses_what_is_not_a_pose_list(tmp_path, fmt, content):
    path = tmp_path / "out.txt"
    path.write_bytes(content)
    assert is_our_output(path, fmt) is False


def test_txt_accepts_a_hand_written_pose_list(tmp_path):
    path = tmp_path / "out.txt"
    path.write_text("# poses\na.png 1 0 0 0 0.1 0.2 0.3\n\nb.png 0 1 0 0 1 2 3\n")
    assert is_our_output(path, "visloc") is True


def test_an_unknown_format_is_a_key_error(tmp_path):
    path = tmp_path / "out"
    path.write_bytes(b"")
    with pytest.raises(KeyError, match="yaml"):
        is_our_output(path, "yaml")
