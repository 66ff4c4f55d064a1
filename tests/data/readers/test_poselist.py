"""A pose list plus an image folder: the scale, the scene name, the split, the errors."""

from __future__ import annotations

import pytest

from hgloc.core.errors import DataError
from hgloc.data.readers.base import Problems
from hgloc.data.readers.poselist import POSES_FILE, PoseListScene, check_scale, open_pose_list


def test_check_scale():
    assert check_scale(None) == 1.0
    assert check_scale("2.5") == 2.5
    for bad in (0, -1, float("inf"), float("nan")):
        with pytest.raises(
            ValueError,
            match=r"^--scale must be a positive number \(metres per "
            rf"model unit\), got {float(bad)}$",
        ):
            check_scale(bad)


@pytest.fixture
def project(tmp_path):
    root = tmp_path / "myscene"
    (root / "images" / "q").mkdir(parents=True)
    for n in ("a.png", "b.png", "q/c.png"):
        (root / "images" / n).write_bytes(b"x")
    (root / POSES_FILE).write_text(
        "# name qw qx qy qz tx ty tz\n"
        "a.png 1 0 0 0 1 2 3\n"
        "b.png -1 0 0 0 0 0 1\n"
        "q/c.png 0 1 0 0 0.5 0 0\n"
    )
    return root


def test_open_pose_list(project):
    scene = open_pose_list(
        project / POSES_FILE, project / "images", split={"test_glob": "q/*"}, scale=2.0
    )
    assert isinstance(scene, PoseListScene)
    assert (scene.name, scene.dataset, scene.layout) == ("myscene", "poses", "folder")
    assert scene.images == project / "images" and scene.path == project / POSES_FILE
    train = scene.list_split("train", Problems()).records
    test = scene.list_split("test", Problems()).records
    assert [r.color for r in train] == ["a.png", "b.png"] and [r.color for r in test] == ["q/c.png"]
    assert train[0].qt == (1.0, 0.0, 0.0, 0.0, 2.0, 4.0, 6.0)
    assert train[1].qt == (1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0)  # w >= 0
    assert scene.rows["test"][0].where == f"{project / POSES_FILE}:4"
    assert scene.read_color(test[0]) == b"x"


def test_the_name_can_be_given(project):
    scene = open_pose_list(
        project / POSES_FILE, project / "images", "other", split={"test_glob": "q/*"}
    )
    assert scene.name == "other"


def test_missing_image_folder(project):
    with pytest.raises(
        DataError,
        match=rf"^scene 'myscene': image folder {project}/imgs is not "
        r"a folder \(--images\)$",
    ):
        open_pose_list(project / POSES_FILE, project / "imgs", split={"test_glob": "q/*"})


def test_an_empty_pose_list(project):
    (project / POSES_FILE).write_text("# nothing\n")
    with pytest.raises(DataError, match=rf"^{project / POSES_FILE}: holds no pose$"):
        open_pose_list(project / POSES_FILE, project / "images", split={"test_glob": "q/*"})


def test_a_bad_scale_or_split_stops_before_reading(project):
    with pytest.raises(ValueError, match="--scale must be a positive number"):
        open_pose_list(project / POSES_FILE, project / "images", split={}, scale=-1)
    with pytest.raises(DataError, match="scene 'myscene': no test split: name the test images"):
        open_pose_list(project / POSES_FILE, project / "images", split={})


def test_a_name_leaving_the_folder_names_the_line(project):
    (project / POSES_FILE).write_text("a.png 1 0 0 0 0 0 0\n../x.png 1 0 0 0 0 0 0\n")
    with pytest.raises(DataError, match=rf"^{project / POSES_FILE}:2: image name '../x.png'"):
        open_pose_list(project / POSES_FILE, project / "images", split={"test_glob": "a*"})


def test_a_bad_scene_name(project):
    with pytest.raises(DataError, match="scene name 'a/b' is not a single folder name"):
        open_pose_list(project / POSES_FILE, project / "images", "a/b", split={"test_glob": "q/*"})
