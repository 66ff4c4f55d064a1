"""Folder and zip access: name rules, archives (nested, stored or deflated), trees, discovery."""

from __future__ import annotations

import io
import os
import pickle
import re
import zipfile

import pytest

from hgloc.core.errors import DataError
from hgloc.data.readers.access import (
    Archive,
    FolderTree,
    ZipTree,
    check_image_name,
    check_inside,
    check_scene_name,
    clean_member,
    find_scene_names,
    image_name_problem,
    zip_prefix,
)


@pytest.mark.parametrize(
    ("name", "problem"),
    [
        ("a/b.png", None),
        ("x.jpg", None),
        ("", "empty"),
        (None, "empty"),
        ("a\0b", "a name with a NUL character"),
        ("/etc/x", "an absolute path"),
        ("C:x.png", "an absolute path"),
        ("\\\\srv\\x", "an absolute path"),
        ("../x", "a path with a '..', '.' or empty component"),
        ("a/./b", "a path with a '..', '.' or empty component"),
        ("a//b", "a path with a '..', '.' or empty component"),
        ("..\\x.png", "a path with a '..', '.' or empty component"),
        ("a/", "a path with a '..', '.' or empty component"),
    ],
)
def test_image_name_problem(name, problem):
    assert image_name_problem(name) == problem


def test_check_image_name():
    assert check_image_name("seq1/f.png", "p.txt:3") == "seq1/f.png"
    with pytest.raises(
        DataError,
        match=r"^p.txt:3: image name '../x' is a path with a '..', '.' "
        "or empty component: image names must be relative paths",
    ):
        check_image_name("../x", "p.txt:3")


@pytest.mark.parametrize("bad", ["", ".", "..", "a/b", "a\\b", "a\0", 3])
def test_check_scene_name_refuses(bad):
    with pytest.raises(
        DataError, match=rf"^--scenes {re.escape(repr(bad))} is not a single folder name"
    ):
        check_scene_name(bad, "--scenes")


def test_check_scene_name_accepts():
    assert check_scene_name("chess") == "chess"
    assert check_scene_name("..a") == "..a"


def test_check_inside(tmp_path):
    (tmp_path / "root" / "in").mkdir(parents=True)
    (tmp_path / "out.txt").write_text("x")
    os.symlink(tmp_path / "out.txt", tmp_path / "root" / "link")
    assert (
        check_inside(tmp_path / "root", tmp_path / "root" / "in")
        == (tmp_path / "root" / "in").resolve()
    )
    assert check_inside(tmp_path / "root", tmp_path / "root") == (tmp_path / "root").resolve()
    with pytest.raises(
        DataError,
        match=rf"^L: {tmp_path}/root/link resolves to "
        rf"{(tmp_path / 'out.txt').resolve()}, outside",
    ):
        check_inside(tmp_path / "root", tmp_path / "root" / "link", "L: ")


def test_clean_member():
    assert clean_member("./././a\\b/c") == "a/b/c"
    assert clean_member("//x/y") == "x/y"
    assert clean_member("a/./b") == "a/./b"  # only leading ./ is dropped


def test_zip_prefix():
    names = ["chess/TrainSplit.txt", "other/TestSplit.txt", "deep/er/TrainSplit.txt"]
    assert zip_prefix(names, "chess", {"TrainSplit.txt", "TestSplit.txt"}) == "chess/"
    assert zip_prefix(names, "x", {"TrainSplit.txt", "TestSplit.txt"}) is None  # two candidates
    assert zip_prefix(names[1:], "x", {"TestSplit.txt"}) == "other/"
    assert zip_prefix(["TrainSplit.txt", "a/TrainSplit.txt"], "x", {"TrainSplit.txt"}) == ""
    assert zip_prefix(["deep/er/TrainSplit.txt"], "x", {"TrainSplit.txt"}) is None


def inner_zip(files: dict) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
    return buf.getvalue()


@pytest.fixture
def archive(tmp_path):
    path = tmp_path / "outer.zip"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("top/a.txt", b"hello")
        z.writestr("./top/dot.txt", b"dot")
        z.writestr(zipfile.ZipInfo("top/stored.zip"), inner_zip({"f.txt": b"S"}))
        info = zipfile.ZipInfo("top/deflated.zip")
        info.compress_type = zipfile.ZIP_DEFLATED
        z.writestr(info, inner_zip({"f.txt": b"D"}))
        z.writestr("top/sub/", b"")
        z.writestr("../evil.txt", b"no")
    return path


def test_archive_members_and_nested(archive):
    a = Archive(archive, "scene 'x': ")
    assert sorted(a.infos()) == [
        "../evil.txt",
        "top/a.txt",
        "top/deflated.zip",
        "top/dot.txt",
        "top/stored.zip",
        "top/sub/",
    ]
    assert a.infos()["top/dot.txt"].filename == "./top/dot.txt"
    assert a.nested("top/stored.zip").read("f.txt") == b"S"
    assert a.nested("top/deflated.zip").read("f.txt") == b"D"
    assert a.nested("top/stored.zip") is a.nested("top/stored.zip")  # opened once
    a.close()
    assert a.nested("top/stored.zip").read("f.txt") == b"S"  # reopened
    a.close()


def test_archive_broken_nested_member(archive):
    a = Archive(archive, "scene 'x': ")
    with pytest.raises(
        DataError, match=rf"^scene 'x': broken sequence archive {archive}:top/a.txt: "
    ):
        a.nested("top/a.txt")
    a.close()


def test_archive_that_cannot_be_opened(tmp_path):
    (tmp_path / "bad.zip").write_bytes(b"not a zip")
    with pytest.raises(DataError, match=rf"^L: cannot open archive {tmp_path}/bad.zip: "):
        Archive(tmp_path / "bad.zip", "L: ").zip()
    with pytest.raises(DataError, match="cannot open archive .*missing.zip"):
        Archive(tmp_path / "missing.zip").zip()


def test_archive_pickles_without_handles(archive):
    a = Archive(archive)
    a.nested("top/stored.zip")
    b = pickle.loads(pickle.dumps(a))
    assert b._zip is None and b._nested == {} and b._fd is None
    assert b.zip().read("top/a.txt") == b"hello"
    a.close(), b.close()


def test_zip_tree(archive):
    t = ZipTree(archive, "top/", "L: ")
    assert sorted(t.index()) == ["a.txt", "deflated.zip", "dot.txt", "stored.zip"]  # no folders
    info = t.index()["a.txt"]
    assert t.stamp("a.txt") == f"5:{info.CRC:08x}"
    assert t.stamp("nope") is None
    assert t.read("a.txt") == b"hello" and t.read_text("a.txt") == "hello"
    assert t.read_text("nope") is None
    assert t.describe("a.txt") == f"{archive}:top/a.txt"
    with pytest.raises(DataError, match=rf"^L: missing file {archive}:top/nope$"):
        t.read("nope")
    t.close()


def test_tree_check_refuses_bad_names(archive):
    with pytest.raises(DataError, match=r"^image name '/x' is an absolute path"):
        ZipTree(archive).check("/x")


def test_folder_tree(tmp_path):
    (tmp_path / "img" / "s").mkdir(parents=True)
    (tmp_path / "img" / "s" / "a.png").write_bytes(b"\xef\xbb\xbfabc")
    (tmp_path / "secret").write_text("no")
    os.symlink(tmp_path / "secret", tmp_path / "img" / "link")
    t = FolderTree(tmp_path / "img", "L: ")
    st = (tmp_path / "img" / "s" / "a.png").stat()
    assert t.stamp("s/a.png") == f"6:{st.st_mtime_ns}"
    assert t.stamp("s") is None and t.stamp("nope") is None and t.stamp("link") is None
    assert t.read("s/a.png") == b"\xef\xbb\xbfabc"
    assert t.read_text("s/a.png") == "abc"  # BOM dropped
    assert t.describe("s/a.png") == str(tmp_path / "img" / "s" / "a.png")
    with pytest.raises(DataError, match=rf"^L: missing file {tmp_path}/img/nope$"):
        t.read("nope")
    with pytest.raises(
        DataError,
        match=r"^L: .*img/link: image 'link' resolves to .*secret, "
        "outside the image folder",
    ):
        t.read("link")
    with pytest.raises(DataError, match=r"^L: .*: image name '../secret' is a path with"):
        t.read("../secret")


def test_find_scene_names(tmp_path):
    for name in ("b", "a", "plain"):
        (tmp_path / name).mkdir()
    for name in ("b", "a"):
        (tmp_path / name / "M").touch()
    (tmp_path / "c.zip").write_bytes(b"")
    (tmp_path / "d.ZIP").write_bytes(b"")
    (tmp_path / "e.txt").write_bytes(b"")

    def is_dir(p):
        return (p / "M").is_file()

    def is_zip(p):
        return p.stem != "d"

    assert find_scene_names(tmp_path, "X", is_dir, is_zip) == ["a", "b", "c"]
    assert find_scene_names(tmp_path / "a", "X", is_dir, is_zip) == ["a"]  # a scene root itself


def test_find_scene_names_needs_a_folder(tmp_path):
    with pytest.raises(DataError, match=rf"^7-Scenes root {tmp_path}/nope is not a folder$"):
        find_scene_names(tmp_path / "nope", "7-Scenes", lambda p: False, lambda p: False)
