"""Scenes from a table of image names with poses: numbering, the test split, the rows, the scene."""

from __future__ import annotations

import math

import pytest

from hgloc.core.errors import DataError
from hgloc.data.readers.access import FolderTree
from hgloc.data.readers.base import Problems
from hgloc.data.readers.imagelist import (
    NO_SPLIT,
    ImageListScene,
    Row,
    canonical_qt,
    number_names,
    select_test,
    split_rows,
)


def test_canonical_qt():
    got = canonical_qt([0.0, 0.0, 0.0, -2.0], [1, 2, 3])
    assert got == (0.0, 0.0, 0.0, -1.0, 1.0, 2.0, 3.0)  # normalised; w = 0 is not flipped
    got = canonical_qt([-1.0, 1.0, 0.0, 0.0], [0, 0, 0])
    assert (
        got[0] > 0
        and math.isclose(got[0], math.sqrt(0.5))
        and math.isclose(got[1], -math.sqrt(0.5))
    )
    assert all(type(v) is float for v in got)


def test_number_names_keeps_cambridge_numbers():
    got = number_names(["seq3/frame00012.png", "seq3/frame00002.png", "seq1/frame00001.png"])
    assert got == {
        "seq3/frame00012.png": (3, 12),
        "seq3/frame00002.png": (3, 2),
        "seq1/frame00001.png": (1, 1),
    }


def test_number_names_falls_back_to_sorted_positions():
    # folders without distinct numbers: positions from 1; frames without them: from 0
    got = number_names(["b/x.png", "b/y.png", "a/img.png"])
    assert got == {"a/img.png": (1, 0), "b/x.png": (2, 0), "b/y.png": (2, 1)}
    # repeated digits do not tell frames apart
    got = number_names(["q/a1.png", "q/b1.png"])
    assert got == {"q/a1.png": (1, 0), "q/b1.png": (1, 1)}
    # numbers beyond int32 are replaced by positions
    assert number_names(["s/99999999999.png"]) == {"s/99999999999.png": (1, 0)}


def test_number_names_top_level_images():
    assert number_names(["img5.png", "img7.png"]) == {"img5.png": (0, 5), "img7.png": (0, 7)}
    # a folder numbered 0 pushes the top level to one past the largest
    got = number_names(["seq0/f1.png", "seq4/f1.png", "top.png"])
    assert got["top.png"] == (5, 0) and got["seq0/f1.png"] == (0, 1)


def test_number_names_dedups():
    assert number_names(["a/f1.png", "a/f1.png"]) == {"a/f1.png": (1, 1)}


NAMES = ["db/1.png", "db/2.png", "query/1.png", "query/2.png"]


def test_select_test_by_glob():
    assert select_test(NAMES, test_glob="query/*") == {"query/1.png", "query/2.png"}
    assert select_test(NAMES, test_glob="*2.png") == {"db/2.png", "query/2.png"}


def test_select_test_by_list(tmp_path):
    lst = tmp_path / "test.txt"
    lst.write_text("\ufeff# query images\nquery/1.png\n\n  db/2.png  \n")
    assert select_test(NAMES, test_list=lst) == {"query/1.png", "db/2.png"}


@pytest.mark.parametrize(
    ("kw", "msg"),
    [
        ({}, rf"^scene 'x': no test split: {NO_SPLIT[:40]}"),
        (
            {"test_list": "f", "test_glob": "*"},
            "^scene 'x': give --test-list or --test-glob, not both$",
        ),
        ({"test_glob": "nope/*"}, r"^--test-glob 'nope/\*' chooses no image of scene 'x'$"),
        (
            {"test_glob": "*"},
            r"^--test-glob '\*' chooses every image of scene 'x': nothing is left",
        ),
    ],
)
def test_select_test_errors(kw, msg):
    with pytest.raises(DataError, match=msg):
        select_test(NAMES, where="scene 'x'", **kw)


def test_select_test_list_errors(tmp_path):
    lst = tmp_path / "t.txt"
    lst.write_text("db/1.png\nquery/1.png\ndb/1.png\n")
    with pytest.raises(
        DataError,
        match=rf"^--test-list {lst}:3: 'db/1.png' is listed twice "
        r"\(first on line 1\)$",
    ):
        select_test(NAMES, test_list=lst)
    lst.write_text("a\nb\nc\nd\nquery/1.png\n")
    with pytest.raises(
        DataError,
        match=rf"^--test-list {lst}: 'a', 'b', 'c' and 1 more not among "
        "the 4 images of scene$",
    ):
        select_test(NAMES, test_list=lst)
    with pytest.raises(DataError, match=rf"^--test-list {tmp_path}/none.txt: cannot read: "):
        select_test(NAMES, test_list=tmp_path / "none.txt")


Q = [[1, 0, 0, 0], [-1, 0, 0, 0], [0, 1, 0, 0], [2, 0, 0, 0]]
T = [[0, 0, 0], [1, 0, 0], [0, 2, 0], [0, 0, 3]]


def test_split_rows():
    rows = split_rows(
        NAMES, Q, T, split={"test_glob": "query/*"}, scene="x", source="p.txt", scale=2.0
    )
    assert [r.name for r in rows["train"]] == ["db/1.png", "db/2.png"]
    assert [r.name for r in rows["test"]] == ["query/1.png", "query/2.png"]
    assert rows["train"][1] == Row(
        "db/2.png", (1.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0), "p.txt:db/2.png"
    )
    assert rows["test"][1].qt == (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 6.0)


def test_split_rows_errors_name_the_line():
    wheres = ["p.txt:1", "p.txt:2", "p.txt:3", "p.txt:4"]
    split = {"test_glob": "query/*"}
    with pytest.raises(DataError, match=r"^p.txt:2: image name '../x' is a path"):
        split_rows(
            ["db/1.png", "../x"], Q[:2], T[:2], split=split, scene="x", source="p", wheres=wheres
        )
    with pytest.raises(
        DataError, match=r"^p.txt:3: image 'db/1.png' is listed twice \(first at p.txt:1\)$"
    ):
        split_rows(
            ["db/1.png", "query/1.png", "db/1.png"],
            Q[:3],
            T[:3],
            split=split,
            scene="x",
            source="p",
            wheres=wheres,
        )
    with pytest.raises(DataError, match=r"^p.txt:3: translation 0 20000 0 is more than 10000 m"):
        split_rows(NAMES, Q, T, split=split, scene="x", source="p", scale=1e4, wheres=wheres)


@pytest.fixture
def scene(tmp_path):
    (tmp_path / "img" / "seq2").mkdir(parents=True)
    for n in ("seq2/f3.png", "seq2/f1.png", "top9.png"):
        (tmp_path / "img" / n).write_bytes(n.encode())
    qt = (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    rows = {
        "train": [
            Row("seq2/f3.png", qt, "p:1"),
            Row("seq2/f1.png", qt, "p:2"),
            Row("gone.png", qt, "p:5"),
        ],
        "test": [Row("top9.png", qt, "p:3")],
    }
    tree = FolderTree(tmp_path / "img", "scene 'x': ")
    return ImageListScene(
        tmp_path / "p.txt", "x", tree, rows, bad={"train": [(DataError("p:4: bad line"), "p:4")]}
    )


def test_scene_lists_in_order_with_numbers(scene):
    problems = Problems("skip")
    listing = scene.list_split("train", problems)
    assert [(r.color, r.seq, r.frame) for r in listing.records] == [
        ("gone.png", 0, 0),
        ("seq2/f1.png", 2, 1),
        ("seq2/f3.png", 2, 3),
    ]
    assert listing.sequences == [0, 2]
    assert listing.records[0].stamp == ("-", "-", "-")  # absent file
    assert listing.records[1].stamp[0].startswith("11:")
    assert problems.entries == [
        {"split": "train", "seq": None, "frame": None, "file": "p:4", "reason": "p:4: bad line"}
    ]
    test = scene.list_split("test", Problems()).records
    # top9.png shares the top level with gone.png, which has no number: sorted positions
    assert [(r.color, r.seq, r.frame, r.split) for r in test] == [("top9.png", 0, 1, "test")]


def test_scene_bad_lines_raise_with_fail(scene):
    with pytest.raises(DataError, match="^p:4: bad line$"):
        scene.list_split("train", Problems("fail"))


def test_scene_reads_colour_only(scene):
    rec = scene.list_split("test", Problems()).records[0]
    assert scene.read_color(rec) == b"top9.png"
    assert scene.describe(rec).endswith("img/top9.png")
    assert scene.describe(name="a.png").endswith("img/a.png")
    assert scene.camera_pose(rec)[0].tolist() == [1.0, 0.0, 0.0, 0.0]
    with pytest.raises(DataError, match=r"^scene 'x': missing file"):
        scene.read_depth(rec)
    with pytest.raises(DataError, match=r"^scene 'x':  has no pose files$"):
        scene.read(rec, "pose")


def test_scene_refuses_an_image_in_both_splits(tmp_path):
    qt = (1.0, 0, 0, 0, 0, 0, 0)
    rows = {"train": [Row("a.png", qt, "p:1")], "test": [Row("a.png", qt, "p:2")]}
    with pytest.raises(
        DataError,
        match=r"^scene 'x': 1 image\(s\) in both the train and the "
        "test split, e.g. 'a.png'$",
    ):
        ImageListScene(tmp_path, "x", FolderTree(tmp_path), rows)
