"""The "fail loudly" cases seen by a demanding user, end to end through the CLI.

(Geometry, prepare, checkpoint files and localize inputs have their own tests:
test_geometry, data/test_prepare_failures, test_checkpoint, test_localize.)
"""

from __future__ import annotations

import io
import pickle
import zipfile

import numpy as np
import pytest
import torch

from hgloc.core.errors import DataError
from hgloc.data.images import decode_color, decode_depth
from hgloc.data.readers.sevenscenes import find_scenes, open_scene
from hgloc.data.readers.sevenscenes.layout import format_pose, format_split, parse_pose
from hgloc.geometry import check_pose_matrix, matrix_to_pose
from tests.data.scene_tree import FRAMES, SIZE, png_bytes, write_folder, write_zip


def test_matrix_rules_are_the_readers_rules():
    from hgloc.data.readers.sevenscenes.layout import parse_pose
    from hgloc.geometry import matrix_to_pose

    T = torch.eye(4)
    T[3, 3] = 5
    with pytest.raises(ValueError, match="last row") as lib:
        matrix_to_pose(T)
    text = "\n".join(" ".join(f"{v:g}" for v in row) for row in T.tolist())
    with pytest.raises(ValueError) as reader:
        parse_pose(text, "frame-000000.pose.txt")
    assert str(lib.value) in str(reader.value) and "frame-000000.pose.txt" in str(reader.value)


@pytest.fixture(params=["folder", "zip"])
def root(request, folder_root, zip_root):
    return folder_root if request.param == "folder" else zip_root


def _last_row_5() -> np.ndarray:
    T = np.eye(4)
    T[3, 3] = 5.0
    return T


def _geometry_message(T: np.ndarray) -> str:
    with pytest.raises(ValueError) as err:
        matrix_to_pose(T)
    return str(err.value)


def test_find_scenes_both_layouts(root):
    assert find_scenes(root) == ["chess"]


def test_find_scenes_any_name_and_scene_root(tmp_path, chess_files):
    write_folder(tmp_path, "myroom", chess_files[0])
    write_zip(tmp_path, "other", chess_files[0])
    (tmp_path / "notes").mkdir()
    assert find_scenes(tmp_path) == ["myroom", "other"]
    assert find_scenes(tmp_path / "myroom") == ["myroom"]
    assert open_scene(tmp_path / "myroom", "myroom").frames("test")


def test_frames_ordered_by_sequence_and_number(root, chess_files):
    src = open_scene(root, "chess")
    train = src.frames("train")
    assert [(r.seq, r.frame) for r in train] == [(s, f) for s in (1, 2) for f in FRAMES[s]]
    assert [(r.seq, r.frame) for r in src.frames("test")] == [(3, f) for f in FRAMES[3]]
    assert {r.split for r in train} == {"train"}
    _, poses = chess_files
    for rec in train[:2] + src.frames("test")[-1:]:
        np.testing.assert_allclose(src.read_pose(rec), poses[rec.seq, rec.frame], atol=1e-6)
        assert decode_color(src.read_color(rec)).shape == (3, *SIZE)
        depth = decode_depth(src.read_depth(rec))
        assert depth.dtype == np.uint16 and depth[0, 0] == 0 and depth[1, 0] == 65535


def test_splits_come_from_split_files(tmp_path, chess_files):
    files = dict(chess_files[0])
    files["TrainSplit.txt"] = format_split([2]).encode()
    files["TestSplit.txt"] = format_split([1, 3]).encode()
    src = open_scene(write_folder(tmp_path, "chess", files).parent, "chess")
    assert {r.seq for r in src.frames("train")} == {2}
    assert {r.seq for r in src.frames("test")} == {1, 3}


def test_source_pickles_and_reads_after(root):
    src = open_scene(root, "chess")
    rec = src.frames("test")[1]
    data = src.read_color(rec)  # opens handles in this process
    clone = pickle.loads(pickle.dumps(src))
    assert clone.read_color(rec) == data
    src.close()
    assert src.read_color(rec) == data  # reopened lazily


def test_zip_ignores_foreign_and_unsafe_members(tmp_path, chess_files):
    files = chess_files[0]
    inner = io.BytesIO()
    with zipfile.ZipFile(inner, "w") as z:
        for rel, data in files.items():
            if rel.startswith("seq-01/"):
                z.writestr(rel, data)
        z.writestr("../../evil/frame-000099.color.png", b"x")
        z.writestr("__MACOSX/seq-01/frame-000098.color.png", b"x")
    with zipfile.ZipFile(tmp_path / "chess.zip", "w") as z:
        z.writestr("chess/TrainSplit.txt", format_split([1]))
        z.writestr("chess/TestSplit.txt", format_split([2]))  # never a train sequence
        z.writestr("chess/seq-01.zip", inner.getvalue())
    frames = open_scene(tmp_path, "chess").frames("train")
    assert [r.frame for r in frames] == FRAMES[1]
    assert not (tmp_path.parent / "evil").exists()


def test_missing_split_file_and_sequence(tmp_path, chess_files):
    files = {k: v for k, v in chess_files[0].items() if k != "TestSplit.txt"}
    src = open_scene(write_folder(tmp_path, "chess", files).parent, "chess")
    with pytest.raises(DataError, match="TestSplit.txt"):
        src.frames("test")
    (tmp_path / "chess" / "TestSplit.txt").write_text(format_split([9]))
    with pytest.raises(DataError, match="seq-09"):
        src.frames("test")


def test_unknown_scene_and_empty_root(tmp_path):
    with pytest.raises(DataError, match="'nope' not found"):
        open_scene(tmp_path, "nope")
    assert find_scenes(tmp_path) == []
    with pytest.raises(DataError, match="not a folder"):
        find_scenes(tmp_path / "missing")


def test_decode_errors_name_the_file():
    good = png_bytes(np.zeros((4, 5, 3), np.uint8))
    with pytest.raises(DataError, match="a.png"):
        decode_color(good[: len(good) // 2], "a.png")
    with pytest.raises(DataError, match="b.png"):
        decode_color(b"", "b.png")
    with pytest.raises(DataError, match="16-bit"):
        decode_depth(good, "c.png")
    img = decode_color(good, "a.png")
    assert img.dtype == torch.uint8 and img.shape == (3, 4, 5)


def test_unreadable_file_names_it(folder_root):
    src = open_scene(folder_root, "chess")
    rec = src.frames("train")[0]
    (folder_root / "chess" / rec.color).unlink()  # listed, then gone: an OS error on read
    with pytest.raises(DataError, match="cannot read .*frame-000000.color.png"):
        src.read_color(rec)


@pytest.mark.parametrize("layout", ["folder", "zip"])
def test_read_pose_rejects_what_matrix_to_pose_rejects(layout, tmp_path, chess_files):
    files = dict(chess_files[0])
    files["seq-01/frame-000001.pose.txt"] = format_pose(_last_row_5()).encode()
    (write_folder if layout == "folder" else write_zip)(tmp_path, "chess", files)
    src = open_scene(tmp_path, "chess")
    rec = next(r for r in src.frames("train") if (r.seq, r.frame) == (1, 1))
    with pytest.raises(DataError) as err:
        src.read_pose(rec)
    msg = str(err.value)
    expected = _geometry_message(_last_row_5())
    assert expected == "pose matrix has last row 0 0 0 5, not 0 0 0 1 (tolerance 1e-05)"
    assert msg.endswith(expected) and "frame-000001.pose.txt" in msg and "chess" in msg
    other = next(r for r in src.frames("train") if (r.seq, r.frame) == (1, 0))
    assert src.read_pose(other).shape == (4, 4)


@pytest.mark.parametrize(
    "T",
    [
        _last_row_5(),
        np.diag([2.0, 2.0, 2.0, 1.0]),  # not a rotation
        np.diag([1.0, 1.0, -1.0, 1.0]),  # a reflection
        np.where(np.eye(4) > 0, np.nan, 0.0),  # non-finite
    ],
    ids=["last_row", "scaled", "reflection", "nan"],
)
def test_parse_pose_uses_check_pose_matrix(T):
    with pytest.raises(ValueError) as want:
        check_pose_matrix(T)
    with pytest.raises(ValueError) as got:
        parse_pose(" ".join(f"{v:.7e}" for v in T.flat), "x/frame-000007.pose.txt")
    assert str(got.value) == f"x/frame-000007.pose.txt: malformed pose file: {want.value}"
    assert _geometry_message(T) == str(want.value)
