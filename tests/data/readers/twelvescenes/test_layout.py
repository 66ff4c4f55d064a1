"""12-Scenes layout: frame and scene names, info.txt and split.txt parsing and writing."""

from __future__ import annotations

import re

import numpy as np
import pytest

from hgloc.core.errors import DataError
from hgloc.data.readers.twelvescenes.layout import (
    ARCHIVES,
    FRAME_RE,
    KIND_OF,
    MAX_FRAME,
    ROOMS,
    color_from_depth,
    format_info,
    format_split,
    frame_name,
    parse_info,
    parse_split,
    scene_parts,
)

K = np.array([[20.0, 0, 8], [0, 22.0, 6], [0, 0, 1]])
EYE = " ".join(["1", "0", "0", "0", "0"] * 3 + ["1"])
INFO = (
    "m_versionNumber = 4\n"
    "m_colorWidth = 640\n"
    "m_colorHeight = 480\n"
    "m_depthWidth = 320\n"
    "m_depthHeight = 240\n"
    "m_calibrationColorIntrinsic = 572 0 320 0 0 573 240 0 0 0 1 0 0 0 0 1\n"
    "m_calibrationDepthIntrinsic = 286 0 160 0 0 287 120 0 0 0 1 0 0 0 0 1\n"
)


def _info_line(text: str, key: str, value: str) -> str:
    return re.sub(rf"^{key} = .*$", f"{key} = {value}", text, flags=re.MULTILINE)


def test_rooms_and_archives():
    assert ARCHIVES == ("apt1.zip", "apt2.zip", "office1.zip", "office2.zip")
    assert sum(len(r) for r in ROOMS.values()) == 12
    assert ROOMS["office2"] == ("5a", "5b")


@pytest.mark.parametrize(
    ("frame", "kind", "name"),
    [
        (178, "color", "data/frame-000178.color.jpg"),
        (0, "depth", "data/frame-000000.depth.png"),
        (12, "pose", "data/frame-000012.pose.txt"),
        (1234567, "color", "data/frame-1234567.color.jpg"),
    ],
)
def test_frame_name(frame, kind, name):
    assert frame_name(frame, kind) == name


def test_frame_name_defaults_to_colour_and_matches_frame_re():
    name = frame_name(np.int64(7))
    assert name == "data/frame-000007.color.jpg"
    m = FRAME_RE.match(name.removeprefix("data/"))
    assert m is not None and m.groups() == ("000007", "color.jpg")
    assert KIND_OF[m.group(2)] == "color"


def test_frame_name_of_an_unknown_kind_is_a_key_error():
    with pytest.raises(KeyError):
        frame_name(1, "normals")


@pytest.mark.parametrize("name", ["frame-1.color.png", "frame-.color.jpg", "x/frame-1.pose.txt"])
def test_frame_re_refuses_other_names(name):
    assert FRAME_RE.match(name) is None


@pytest.mark.parametrize(
    ("name", "parts"),
    [
        ("apt1-kitchen", ("apt1", "kitchen")),
        ("office2-5a", ("office2", "5a")),
        ("a-b-c", ("a", "b-c")),
        ("apt1", None),
        ("-kitchen", None),
        ("apt1-", None),
        ("", None),
    ],
)
def test_scene_parts(name, parts):
    assert scene_parts(name) == parts


# -- info.txt -----------------------------------------------------------------------------------


def test_parse_info_reads_sizes_and_intrinsics():
    assert parse_info(INFO) == {
        "color": {"width": 640, "height": 480, "fx": 572.0, "fy": 573.0, "cx": 320.0, "cy": 240.0},
        "depth": {"width": 320, "height": 240, "fx": 286.0, "fy": 287.0, "cx": 160.0, "cy": 120.0},
    }


def test_parse_info_reads_extrinsics_bom_crlf_blank_lines_and_ignores_other_keys():
    shifted = "1 0 0 0.5 0 1 0 0 0 0 1 0 0 0 0 1"
    text = (
        "\ufeff"
        + INFO.replace("\n", "\r\n")
        + (
            f"\r\n\r\nm_calibrationColorExtrinsic = {EYE}\r\n"
            f"m_calibrationDepthExtrinsic = {shifted}\r\nm_frames.size = 100\r\n"
        )
    )
    info = parse_info(text)
    assert info["color_extrinsic"] == np.eye(4).tolist()
    depth = np.eye(4)
    depth[0, 3] = 0.5
    assert info["depth_extrinsic"] == depth.tolist()
    assert info["color"]["fx"] == 572.0


def test_color_from_depth_is_the_identity_of_identity_or_absent_extrinsics():
    assert np.array_equal(color_from_depth(parse_info(INFO)), np.eye(4))  # none given
    assert np.array_equal(color_from_depth(parse_info(format_info(K, (12, 16)))), np.eye(4))


@pytest.mark.parametrize("key", ["m_calibrationColorExtrinsic", "m_calibrationDepthExtrinsic"])
def test_color_from_depth_refuses_other_extrinsics_naming_info_txt(key):
    info = parse_info(INFO + f"{key} = 1 0 0 0.025 0 1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(
        DataError,
        match=rf"^apt1/kitchen/info.txt: {key} is not the identity "
        r"\(1 0 0 0.025 .*\): the convention of 12-Scenes' extrinsics .* is "
        "undocumented",
    ):
        color_from_depth(info, "apt1/kitchen/info.txt")


def test_format_info_round_trips_and_scales_the_depth_camera():
    info = parse_info(format_info(K, (12, 16), depth_size=(6, 8)))
    assert info["color"] == {
        "width": 16,
        "height": 12,
        "fx": 20.0,
        "fy": 22.0,
        "cx": 8.0,
        "cy": 6.0,
    }
    assert info["depth"] == {"width": 8, "height": 6, "fx": 10.0, "fy": 11.0, "cx": 4.0, "cy": 3.0}
    assert info["color_extrinsic"] == info["depth_extrinsic"] == np.eye(4).tolist()


def test_format_info_without_depth_size_gives_the_same_camera():
    info = parse_info(format_info(K, (12, 16)))
    assert info["depth"] == info["color"]


def test_format_info_text():
    text = format_info(K, (12, 16))
    assert text.splitlines()[:7] == [
        "m_versionNumber = 4",
        "m_sensorName = hgloc synth",
        "m_colorWidth = 16",
        "m_colorHeight = 12",
        "m_depthWidth = 16",
        "m_depthHeight = 12",
        "m_depthShift = 1000",
    ]
    assert "m_calibrationColorIntrinsic = 20 0 8 0 0 22 6 0 0 0 1 0 0 0 0 1\n" in text
    assert text.endswith(f"m_calibrationDepthExtrinsic = {EYE}\n")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (INFO + "no equals sign\n", "cam/info.txt:8: expected 'key = value', got 'no equals sign'"),
        (INFO + " = 3\n", "cam/info.txt:8: expected 'key = value', got '= 3'"),
        (
            INFO + "\nm_colorWidth = 640\n",
            "cam/info.txt:9: m_colorWidth given twice (first on cam/info.txt:2)",
        ),
        (
            "m_colorWidth = 640\nm_depthWidth = 320\n",
            "cam/info.txt: lacks m_colorHeight, m_depthHeight, m_calibrationColorIntrinsic, "
            "m_calibrationDepthIntrinsic",
        ),
        (
            _info_line(INFO, "m_colorHeight", "0"),
            "cam/info.txt:3: expected a size of 1 to 65536 pixels, got '0'",
        ),
        (
            _info_line(INFO, "m_depthWidth", "65537"),
            "cam/info.txt:4: expected a size of 1 to 65536 pixels, got '65537'",
        ),
        (
            _info_line(INFO, "m_colorWidth", "64.5"),
            "cam/info.txt:2: expected a size of 1 to 65536 pixels, got '64.5'",
        ),
        (
            _info_line(INFO, "m_calibrationColorIntrinsic", "1 0 0"),
            "cam/info.txt:6: expected 16 finite numbers, got '1 0 0'",
        ),
        (
            _info_line(INFO, "m_calibrationDepthIntrinsic", "nan " * 15 + "1"),
            "cam/info.txt:7: expected 16 finite numbers, got '" + "nan " * 15 + "1'",
        ),
        (
            _info_line(INFO, "m_calibrationDepthIntrinsic", "a " * 15 + "1"),
            "cam/info.txt:7: expected 16 finite numbers, got '" + "a " * 15 + "1'",
        ),
        (
            _info_line(
                INFO, "m_calibrationColorIntrinsic", "0 0 320 0 0 573 240 0 " + "0 " * 7 + "1"
            ),
            "cam/info.txt:6: focal lengths fx=0, fy=573 must be positive",
        ),
        (
            _info_line(
                INFO, "m_calibrationDepthIntrinsic", "286 0 160 0 0 -2 120 0 " + "0 " * 7 + "1"
            ),
            "cam/info.txt:7: focal lengths fx=286, fy=-2 must be positive",
        ),
        (
            INFO + "m_calibrationColorExtrinsic = 1 0 0 1\n",
            "cam/info.txt:8: expected 16 finite numbers, got '1 0 0 1'",
        ),
    ],
)
def test_parse_info_errors_name_the_file_and_line(text, message):
    with pytest.raises(DataError) as err:
        parse_info(text, where="cam/info.txt")
    assert str(err.value) == message


def test_parse_info_names_info_txt_by_default():
    with pytest.raises(DataError, match=r"^info\.txt:1: expected 'key = value', got 'x'$"):
        parse_info("x\n")


# -- split.txt ----------------------------------------------------------------------------------


def test_format_split_text():
    assert format_split(2, 6) == (
        "sequence0 [frames=2]  [start=0 ; end=1]\nsequence1 [frames=4]  [start=2 ; end=5]\n"
    )
    assert format_split(3, 3) == "sequence0 [frames=3]  [start=0 ; end=2]\n"


@pytest.mark.parametrize(("test", "total"), [(2, 6), (3, 3), (1, 100)])
def test_parse_split_reads_format_split(test, total):
    assert parse_split(format_split(test, total)) == (0, test)


def test_parse_split_takes_the_first_line_and_is_lenient_on_spacing_and_case():
    text = "\ufeff\r\nSequence4 [Frames=10][start=0;end=9]\r\n\r\nsequence7 [frames=5] [start=10 ; end=14]\r\n"
    assert parse_split(text) == (4, 10)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "sequence0 [frames=2]  [start=0 ; end=1]\nbogus\n",
            "s/split.txt:2: expected 'sequenceK [frames=F]  [start=S ; end=E]', got 'bogus'",
        ),
        (
            "sequence0 [frames=3]  [start=0 ; end=1]\n",
            "s/split.txt:1: frames=3, start=0, end=1 do not fit (expected start=0 and frames = "
            "end - start + 1 >= 1)",
        ),
        (
            "sequence0 [frames=2]  [start=1 ; end=2]\n",
            "s/split.txt:1: frames=2, start=1, end=2 do not fit (expected start=0 and frames = "
            "end - start + 1 >= 1)",
        ),
        (
            "sequence0 [frames=0]  [start=0 ; end=-1]\n",
            "s/split.txt:1: expected 'sequenceK [frames=F]  [start=S ; end=E]', got "
            "'sequence0 [frames=0]  [start=0 ; end=-1]'",
        ),
        (
            "\nsequence0 [frames=2]  [start=0 ; end=1]\nsequence1 [frames=2]  [start=3 ; end=4]\n",
            "s/split.txt:3: frames=2, start=3, end=4 do not fit (expected start=2 and frames = "
            "end - start + 1 >= 1)",
        ),
        (
            f"sequence0 [frames={MAX_FRAME + 1}]  [start=0 ; end={MAX_FRAME}]\n"
            f"sequence1 [frames=1]  [start={MAX_FRAME + 1} ; end={MAX_FRAME + 1}]\n",
            f"s/split.txt:2: frames=1, start={MAX_FRAME + 1}, end={MAX_FRAME + 1} do not fit "
            f"(expected start={MAX_FRAME + 1} and frames = end - start + 1 >= 1)",
        ),
        ("", "s/split.txt: lists no sequence"),
        ("\n  \n", "s/split.txt: lists no sequence"),
    ],
)
def test_parse_split_errors_name_the_file_and_line(text, message):
    with pytest.raises(DataError) as err:
        parse_split(text, where="s/split.txt")
    assert str(err.value) == message


def test_parse_split_names_split_txt_by_default():
    with pytest.raises(DataError, match=r"^split\.txt: lists no sequence$"):
        parse_split("")
