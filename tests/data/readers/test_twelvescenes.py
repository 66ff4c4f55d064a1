"""12-Scenes: rooms from folders and apartment archives, the DSAC* split, INF poses, info.txt."""

from __future__ import annotations

import json
import pickle

import numpy as np
import pytest
import torch
from torchvision.io import encode_jpeg

from hgloc.core.errors import DataError
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.data.readers.base import Problems
from hgloc.data.readers.formats import check_options, detect_format
from hgloc.data.readers.sevenscenes.layout import format_pose
from hgloc.data.readers.twelvescenes import find_scenes, open_scene
from hgloc.data.readers.twelvescenes.layout import (
    format_info,
    format_split,
    parse_info,
    parse_split,
    scene_parts,
)
from hgloc.synth.writer import group_files, write_tree

K = np.array([[20.0, 0, 8], [0, 20.0, 6], [0, 0, 1]])
INF = "INF INF INF INF\nINF INF INF INF\nINF INF INF INF\nINF INF INF INF\n"


def _pose(frame: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (0.1 * frame, 0.0, 1.0)
    return T


def _files(frames: int = 6, test: int = 2, inf=(3,)) -> dict[str, bytes]:
    jpeg = encode_jpeg(torch.full((3, 12, 16), 100, dtype=torch.uint8)).numpy().tobytes()
    files = {
        "info.txt": format_info(K, (12, 16)).encode(),
        "split.txt": format_split(test, frames).encode(),
    }
    for n in range(frames):
        files[f"data/frame-{n:06d}.color.jpg"] = jpeg
        pose = INF if n in inf else format_pose(_pose(n))
        files[f"data/frame-{n:06d}.pose.txt"] = pose.encode()
    return files


def _write(root, layout: str, files: dict, apt: str = "apt1", room: str = "kitchen"):
    if layout == "folder":
        write_tree(root / apt / room, group_files(files))
    else:
        write_tree(
            root / f"{apt}.zip", group_files({f"{room}/{k}": v for k, v in files.items()}), "zip"
        )
    return root


@pytest.mark.parametrize("layout", ["folder", "zip"])
def test_rooms_split_and_inf_poses(layout, tmp_path):
    root = _write(tmp_path, layout, _files())
    assert find_scenes(root) == ["apt1-kitchen"] and detect_format(root) == "12scenes"
    problems = Problems("fail")  # INF poses are skipped whatever --on-error says
    with open_scene(root, "apt1-kitchen") as src:
        test, train = src.list_split("test", problems), src.list_split("train", problems)
        assert [(r.seq, r.frame) for r in test.records] == [(0, 0), (0, 1)]
        assert [(r.seq, r.frame) for r in train.records] == [(1, 2), (1, 4), (1, 5)]
        assert test.sequences == [0] and train.sequences == [1]
        assert problems.entries == [
            {
                "split": "train",
                "seq": 1,
                "frame": 3,
                "file": "data/frame-000003.pose.txt",
                "reason": problems.entries[0]["reason"],
            }
        ]
        assert "INF" in problems.entries[0]["reason"]
        q, t = src.camera_pose(train.records[0])
        assert np.allclose(q, [1, 0, 0, 0]) and np.allclose(t, [0.2, 0, 1])
        assert src.intrinsics["color"] == {
            "width": 16,
            "height": 12,
            "fx": 20.0,
            "fy": 20.0,
            "cx": 8.0,
            "cy": 6.0,
        }
        assert src.layout == layout
        clone = pickle.loads(pickle.dumps(src))
        assert clone.read_color(train.records[0]) == src.read_color(train.records[0])
        assert len(clone.list_split("test", Problems("fail")).records) == 2


def test_roots_apartment_and_room_folders(tmp_path):
    _write(tmp_path, "folder", _files())
    _write(tmp_path, "folder", _files(), room="living")
    _write(tmp_path, "zip", _files(), apt="office2", room="5a")
    assert find_scenes(tmp_path) == ["apt1-kitchen", "apt1-living", "office2-5a"]
    assert find_scenes(tmp_path / "apt1") == ["apt1-kitchen", "apt1-living"]
    assert find_scenes(tmp_path / "apt1" / "living") == ["apt1-living"]
    with open_scene(tmp_path / "apt1" / "living", "apt1-living") as src:
        assert len(src.list_split("test", Problems()).records) == 2
    with pytest.raises(DataError, match=r"not found .*found: apt1-kitchen, apt1-living"):
        open_scene(tmp_path, "apt2-bed")
    assert scene_parts("office2-5a") == ("office2", "5a") and scene_parts("synthroom") is None


def test_prepare_keeps_frames_with_poses_and_stores_intrinsics(tmp_path):
    root = _write(tmp_path / "raw", "zip", _files())
    (path,) = prepare(
        PrepareConfig(
            root=root,
            out=tmp_path / "data",
            format="12scenes",
            workers=0,
            image_size=8,
            progress=False,
        )
    )
    m = json.loads(path.read_text())
    assert m["dataset"] == "12scenes" and m["units"] == "m" and path.parent.name == "apt1-kitchen"
    assert m["splits"]["test"]["frames"] == 2 and m["splits"]["train"]["frames"] == 3
    assert [e["frame"] for e in m["skipped"]] == [3]
    assert m["source"]["intrinsics"]["depth"]["fx"] == 20.0
    assert m["source"]["layout"] == "zip" and m["source"]["path"].endswith("apt1.zip")


MSVC_INF = "-1.#INF00 -1.#INF00 -1.#INF00 -1.#INF00\n" * 4


@pytest.mark.parametrize(
    "pose",
    [
        MSVC_INF,
        "1 0 0 -1.#INF00\n0 1 0 0\n0 0 1 0\n0 0 0 1\n",
        "1 0 0 inf\n0 1 0 0\n0 0 1 0\n0 0 0 1\n",
    ],
    ids=["msvc", "msvc-one", "python"],
)
def test_an_msvc_infinity_is_an_invalid_pose_skipped_and_counted(tmp_path, pose):
    # DSAC*'s setup_12scenes.py: a pose file with a line containing INF has no pose.
    files = _files(inf=())
    files["data/frame-000004.pose.txt"] = pose.encode()
    root = _write(tmp_path / "raw", "folder", files)
    (path,) = prepare(
        PrepareConfig(
            root=root,
            out=tmp_path / "data",
            format="12scenes",
            workers=0,
            image_size=8,
            progress=False,
        )
    )
    m = json.loads(path.read_text())
    assert m["splits"]["train"]["frames"] == 3 and [e["frame"] for e in m["skipped"]] == [4]
    assert "holds INF values: the frame has no pose" in m["skipped"][0]["reason"]


def test_a_bad_pose_follows_on_error(tmp_path):
    files = _files()
    files["data/frame-000004.pose.txt"] = b"1 2 3\n"
    root = _write(tmp_path / "raw", "folder", files)
    with pytest.raises(DataError, match=r"frame-000004\.pose\.txt.*expected 16 values"):
        prepare(
            PrepareConfig(root=root, out=tmp_path / "a", workers=0, image_size=8, progress=False)
        )
    (path,) = prepare(
        PrepareConfig(
            root=root, out=tmp_path / "b", workers=0, image_size=8, on_error="skip", progress=False
        )
    )
    assert [e["frame"] for e in json.loads(path.read_text())["skipped"]] == [3, 4]


def test_symlink_out_of_the_room_is_refused(tmp_path):
    root = _write(tmp_path / "raw", "folder", _files())
    outside = tmp_path / "secret.jpg"
    outside.write_bytes(b"not yours")
    color = root / "apt1" / "kitchen" / "data" / "frame-000005.color.jpg"
    color.unlink()
    color.symlink_to(outside)
    with open_scene(root, "apt1-kitchen") as src:
        with pytest.raises(DataError, match="outside the image folder"):
            src.list_split("train", Problems("fail"))
        problems = Problems("skip")
        assert [r.frame for r in src.list_split("train", problems).records] == [2, 4]
        assert problems.entries[-1]["file"] == "data/frame-000005.color.jpg"


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda t: t.replace("m_colorWidth = 16\n", ""), "lacks m_colorWidth"),
        (lambda t: t + "m_colorHeight = 12\n", r"info.txt:12: m_colorHeight given twice"),
        (lambda t: t.replace("m_colorWidth = 16", "m_colorWidth = -4"), r"info.txt:3: .*size"),
        (lambda t: t.replace("20 0 8 0", "20 0 8"), r"info.txt:8: expected 16 finite numbers"),
        (lambda t: t.replace("20 0 8 0", "0 0 8 0"), r"info.txt:8: focal lengths"),
        (lambda t: t + "just words\n", r"info.txt:12: expected 'key = value'"),
    ],
)
def test_info_txt_is_checked(change, message):
    text = change(format_info(K, (12, 16)))
    with pytest.raises(DataError, match=message):
        parse_info(text, "info.txt")


def test_info_txt_reads_the_matrix_row_by_row():
    text = format_info(np.array([[30.0, 0, 7], [0, 31.0, 5], [0, 0, 1]]), (10, 14), (5, 7))
    info = parse_info(text)
    assert info["color"] == {
        "width": 14,
        "height": 10,
        "fx": 30.0,
        "fy": 31.0,
        "cx": 7.0,
        "cy": 5.0,
    }
    assert info["depth"] == {"width": 7, "height": 5, "fx": 15.0, "fy": 15.5, "cx": 3.5, "cy": 2.5}


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("sequence0 [frames=357]\n", "split.txt:1: expected 'sequenceK"),
        ("sequence0 [frames=357]  [start=0 ; end=355]\n", "split.txt:1: .*do not fit"),
        (
            "sequence0 [frames=2]  [start=0 ; end=1]\nsequence1 [frames=2]  [start=3 ; end=4]\n",
            "split.txt:2: .*expected start=2",
        ),
        ("\n", "lists no sequence"),
    ],
)
def test_split_txt_is_checked(text, message):
    with pytest.raises(DataError, match=message):
        parse_split(text, "split.txt")
    assert parse_split("sequence0 [frames=357]  [start=0 ; end=356]\r\n") == (0, 357)


def test_a_split_that_leaves_nothing_to_train(tmp_path):
    root = _write(tmp_path, "folder", _files(frames=3, test=3, inf=()))
    with open_scene(root, "apt1-kitchen") as src, pytest.raises(DataError, match="nothing is left"):
        src.list_split("train", Problems())


def test_depth_is_taken_and_input_options_are_not():
    check_options("12scenes", depth=True)  # registered by info.txt: see prepare/test_depth.py
    with pytest.raises(ValueError, match="--scale does not apply to --format 12scenes"):
        check_options("12scenes", depth=True, scale=2.0)
