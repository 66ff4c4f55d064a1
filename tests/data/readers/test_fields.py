"""Strict numbers in text pose files: finite floats, plausible positions, errors naming the line."""

from __future__ import annotations

import pytest

from hgloc.core.errors import DataError
from hgloc.data.readers.fields import MAX_POSITION_M, check_position, parse_numbers


def test_parse_numbers():
    got = parse_numbers(["1", "-2.5", "3e2"], "f.txt:4", ["a", "b", "c"])
    assert got == [1.0, -2.5, 300.0]


def test_parse_numbers_stops_at_the_shorter_of_fields_and_names():
    assert parse_numbers(["1", "2", "3"], "w", ["a", "b"]) == [1.0, 2.0]


@pytest.mark.parametrize(
    ("text", "msg"),
    [
        ("x", r"^f.txt:4: qw is not a number: 'x'$"),
        ("nan", r"^f.txt:4: qw is not finite: 'nan'$"),
        ("-inf", r"^f.txt:4: qw is not finite: '-inf'$"),
        ("", r"^f.txt:4: qw is not a number: ''$"),
    ],
)
def test_parse_numbers_names_the_column_and_line(text, msg):
    with pytest.raises(DataError, match=msg):
        parse_numbers([text], "f.txt:4", ["qw"])


def test_check_position_accepts_up_to_the_limit():
    assert MAX_POSITION_M == 1e4
    check_position([1e4, -1e4, 0], "w")
    check_position([], "w")


def test_check_position_refuses_far_positions():
    with pytest.raises(
        DataError,
        match=r"^p.txt:2: translation 1 20000 0 is more than 10000 m "
        "from the origin: not a plausible position$",
    ):
        check_position([1, 2e4, 0], "p.txt:2", "translation")


def test_check_position_refuses_non_finite():
    with pytest.raises(DataError, match=r"^w: camera centre 1.0 nan 0.0 is not finite$"):
        check_position([1, float("nan"), 0], "w")


def test_read_text_file_names_the_file_and_what_it_is(tmp_path):
    from hgloc.data.readers.fields import read_text_file

    good = tmp_path / "poses.txt"
    good.write_bytes(b"\xef\xbb\xbfa 1\r\nb 2\n")
    assert read_text_file(good, "pose file") == "a 1\nb 2\n"  # BOM dropped, CRLF read as LF
    with pytest.raises(DataError, match=r"nope.txt: pGT file not found"):
        read_text_file(tmp_path / "nope.txt", "pGT file")
    with pytest.raises(DataError, match=r": is a directory, not a pose file"):
        read_text_file(tmp_path, "pose file")
    latin = tmp_path / "latin.txt"
    latin.write_bytes(b"caf\xe9\n")
    with pytest.raises(DataError, match=r"latin.txt: not a UTF-8 text file"):
        read_text_file(latin, "pose file")
