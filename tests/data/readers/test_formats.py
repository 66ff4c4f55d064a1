"""``prepare --format``: detecting a folder's dataset, the options each takes, opening scenes."""

from __future__ import annotations

import contextlib
import zipfile

import pytest

from hgloc.core.errors import DataError
from hgloc.data.readers.formats import (
    FORMATS,
    check_options,
    detect_format,
    open_sources,
)
from hgloc.data.readers.registry import Selection


def test_formats_include_the_four_readers():
    assert {"7scenes", "cambridge", "colmap", "poses"} <= set(FORMATS)


def seven(root, name="chess"):
    (root / name).mkdir(parents=True)
    (root / name / "TrainSplit.txt").write_text("sequence1\n")
    return root


def test_poses_given_means_poses(tmp_path):
    assert detect_format(None, poses=tmp_path / "p.txt") == "poses"


def test_no_input_and_no_folder(tmp_path):
    with pytest.raises(DataError, match=r"^no input: pass --root FOLDER"):
        detect_format(None)
    with pytest.raises(DataError, match=rf"^--root {tmp_path}/x is not a folder$"):
        detect_format(tmp_path / "x")


def test_detects_7scenes_folders_a_scene_itself_and_archives(tmp_path):
    assert detect_format(seven(tmp_path / "a")) == "7scenes"
    assert detect_format(tmp_path / "a" / "chess") == "7scenes"
    (tmp_path / "z").mkdir()
    with zipfile.ZipFile(tmp_path / "z" / "fire.zip", "w") as z:
        z.writestr("fire/TestSplit.txt", "sequence2\n")
    assert detect_format(tmp_path / "z") == "7scenes"


def test_detects_cambridge_and_pose_lists(tmp_path):
    (tmp_path / "c" / "King").mkdir(parents=True)
    (tmp_path / "c" / "King" / "dataset_train.txt").write_text("")
    assert detect_format(tmp_path / "c") == "cambridge"
    (tmp_path / "p").mkdir()
    (tmp_path / "p" / "poses.txt").write_text("")
    assert detect_format(tmp_path / "p") == "poses"


def test_more_than_one_format_names_the_candidates(tmp_path):
    seven(tmp_path)
    (tmp_path / "poses.txt").write_text("")
    with pytest.raises(
        DataError,
        match=r"holds more than one kind of dataset \(7-Scenes scenes "
        r"\(TrainSplit.txt/TestSplit.txt\): chess; a pose list .*\); pass "
        r"--format 7scenes\|poses to say which to prepare$",
    ):
        detect_format(tmp_path)


def test_nothing_recognised_names_broken_archives(tmp_path):
    (tmp_path / "bad.zip").write_bytes(b"not a zip")
    (tmp_path / "other.zip").write_bytes(b"")
    with pytest.raises(
        DataError,
        match=rf"^no dataset recognised in {tmp_path}: expected 7-Scenes"
        r".*; unreadable archives: bad.zip, other.zip$",
    ):
        detect_format(tmp_path)


@pytest.mark.parametrize(
    ("fmt", "given", "msg"),
    [
        (
            "cambridge",
            {"depth": True},
            "--depth does not apply to --format cambridge: only "
            "7-Scenes and 12-Scenes have depth maps",
        ),
        (
            "7scenes",
            {"test_glob": "q/*"},
            "--test-glob does not apply to --format 7scenes: its "
            "split comes from the dataset's own files",
        ),
        (
            "cambridge",
            {"scale": 2.0},
            "--scale does not apply to --format cambridge: its poses are in metres",
        ),
        ("colmap", {"poses": "p.txt"}, "--poses does not apply to --format colmap: it applies to "),
        (
            "7scenes",
            {"images": "d"},
            "--images does not apply to --format 7scenes: it applies to depth",
        ),
    ],
)
def test_check_options_refuses(fmt, given, msg):
    with pytest.raises(ValueError, match="^" + msg.replace("*", r"\*")):
        check_options(fmt, **given)


def test_check_options_accepts():
    check_options("7scenes", depth=True, scale=None, test_list=None, poses=False)
    check_options("12scenes", depth=True, scale=None)
    check_options("poses", poses="p", images="i", test_glob="*", scale=2.0)
    check_options("colmap", images="i", test_list="t", scale=1.0, depth=False)


def test_selection_defaults():
    assert Selection() == Selection(None, None, None, None, None, None, None)


@pytest.mark.parametrize(
    ("fmt", "sel", "err", "msg"),
    [
        ("7scenes", Selection(), DataError, "^--format 7scenes needs --root FOLDER$"),
        ("cambridge", Selection(), DataError, "^--format cambridge needs --root FOLDER$"),
        ("colmap", Selection(), DataError, r"^--format colmap needs --root \(the project"),
        ("poses", Selection(), DataError, "^--format poses needs --poses FILE --images DIR"),
        (
            "poses",
            Selection(scenes=("a", "b")),
            ValueError,
            "^--format poses prepares one scene: give at most one --scenes name$",
        ),
        ("7scenes", Selection(scenes=("../x",)), DataError, "^--scenes '../x' is not a single"),
        ("nope", Selection(), ValueError, "^unknown format 'nope': expected one of 7scenes, "),
    ],
)
def test_open_sources_errors(fmt, sel, err, msg):
    with contextlib.ExitStack() as stack, pytest.raises(err, match=msg):
        open_sources(fmt, sel, stack)


def test_open_sources_unknown_or_missing_scenes(tmp_path):
    with contextlib.ExitStack() as stack:
        with pytest.raises(DataError, match=rf"^no 7-Scenes scene in {tmp_path}: expected"):
            open_sources("7scenes", Selection(root=tmp_path), stack)
        with pytest.raises(DataError, match=rf"^no Cambridge Landmarks scene in {tmp_path}"):
            open_sources("cambridge", Selection(root=tmp_path), stack)
        seven(tmp_path)
        with pytest.raises(
            DataError,
            match=rf"^scene\(s\) fire not found in {tmp_path} "
            r"\(found: chess\)$",
        ):
            open_sources("7scenes", Selection(root=tmp_path, scenes=("fire",)), stack)


def test_open_sources_opens_and_closes_with_the_stack(tmp_path):
    seven(tmp_path, "chess")
    seven(tmp_path, "fire")
    with contextlib.ExitStack() as stack:
        srcs = open_sources("7scenes", Selection(root=tmp_path, scenes=("fire", "fire")), stack)
        assert [s.name for s in srcs] == ["fire"]  # duplicates dropped
        all_srcs = open_sources("7scenes", Selection(root=tmp_path), stack)
        assert [(s.name, s.dataset) for s in all_srcs] == [
            ("chess", "7scenes"),
            ("fire", "7scenes"),
        ]


def test_open_sources_pose_list_defaults_to_root_files(tmp_path):
    (tmp_path / "scene" / "images").mkdir(parents=True)
    (tmp_path / "scene" / "images" / "a.png").write_bytes(b"")
    (tmp_path / "scene" / "images" / "b.png").write_bytes(b"")
    (tmp_path / "scene" / "poses.txt").write_text("a.png 1 0 0 0 0 0 0\nb.png 1 0 0 0 0 0 0\n")
    with contextlib.ExitStack() as stack:
        (src,) = open_sources("poses", Selection(root=tmp_path / "scene", test_glob="b*"), stack)
        assert src.name == "scene" and src.images == tmp_path / "scene" / "images"
        assert [r.name for r in src.rows["test"]] == ["b.png"]
