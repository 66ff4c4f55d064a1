"""7-Scenes formats and facts: pose and split files, names, frame grouping, the shared source."""

from __future__ import annotations

import numpy as np
import pytest

from hgloc.core.errors import DataError
from hgloc.data.readers.base import Problems
from hgloc.data.readers.sevenscenes.folders import FolderScene
from hgloc.data.readers.sevenscenes.layout import (
    SCENES,
    FrameRecord,
    format_pose,
    format_split,
    frame_stem,
    group_frames,
    parse_pose,
    parse_split,
    sequence_dirname,
)


def test_scene_facts():
    assert list(SCENES) == ["chess", "fire", "heads", "office", "pumpkin", "redkitchen", "stairs"]
    assert SCENES["chess"] == {"train": 4000, "test": 2000, "extent": "3x2x1m"}


def test_names():
    assert sequence_dirname(1) == "seq-01" and sequence_dirname(12) == "seq-12"
    assert frame_stem(7) == "frame-000007"


def test_format_pose_is_the_real_files_text():
    T = np.eye(4)
    T[0, 3] = -0.0123
    text = format_pose(T)
    first = text.split("\r\n")[0]
    assert (
        first
        == "\t".join([" 1.0000000e+000", " 0.0000000e+000", " 0.0000000e+000", "-1.2300000e-002"])
        + "\t"
    )
    assert text.count("\r\n") == 4 and text.endswith("\t\r\n")
    with pytest.raises(ValueError, match=r"pose matrix must be 4x4, got shape \(3, 4\)"):
        format_pose(np.zeros((3, 4)))


def test_parse_pose_round_trip():
    T = np.eye(4)
    T[:3, 3] = [1.5, -2.0, 0.25]
    assert np.array_equal(parse_pose("\ufeff" + format_pose(T)), T)


@pytest.mark.parametrize(
    ("text", "msg"),
    [
        ("1 2 3", r"^f: malformed pose file: expected 16 values, found 3$"),
        ("1 x", r"^f: malformed pose file \(could not convert"),
        (" ".join(["1"] * 16), r"^f: malformed pose file: "),
    ],
)
def test_parse_pose_errors_name_the_file(text, msg):
    with pytest.raises(ValueError, match=msg):
        parse_pose(text, "f")


def test_split_files():
    assert format_split([1, 4]) == "sequence1\r\nsequence4\r\n"
    assert parse_split("\ufeffsequence1\r\n\r\n Sequence 4 \n") == [1, 4]
    with pytest.raises(ValueError, match=r"^T.txt: line 2: expected 'sequenceN', got 'seq2'$"):
        parse_split("sequence1\nseq2\n", "T.txt")
    with pytest.raises(ValueError, match=r"^T.txt: lists no sequence$"):
        parse_split("\n \n", "T.txt")


def test_record_names_absent_files_as_the_dataset_would():
    r = FrameRecord("chess", "train", 1, 7, "x.png", None, None, ("-", "-", "-"))
    assert r.name("color") == "x.png"
    assert r.name("pose") == "seq-01/frame-000007.pose.txt"
    assert r.name("depth") == "seq-01/frame-000007.depth.png"


def test_group_frames():
    names = [
        ("frame-000001.color.png", "s/frame-000001.color.png"),
        ("frame-000001.pose.txt", "s/frame-000001.pose.txt"),
        ("frame-000000.depth.png", "s/frame-000000.depth.png"),
        ("thumbs.db", "s/thumbs.db"),
        ("frame-1.color.jpg", "s/x"),
    ]
    assert group_frames(names, "w") == {
        1: {"color": "s/frame-000001.color.png", "pose": "s/frame-000001.pose.txt"},
        0: {"depth": "s/frame-000000.depth.png"},
    }
    dup = [("frame-000001.color.png", "a"), ("frame-0001.color.png", "b")]
    with pytest.raises(DataError, match=r"^w: two files for frame 0001 color: 'a', 'b'$"):
        group_frames(dup, "w")


def scene(tmp_path, train="sequence1\n", test="sequence2\n", frames=((1, 0), (1, 1))):
    root = tmp_path / "chess"
    root.mkdir()
    if train is not None:
        (root / "TrainSplit.txt").write_text(train)
    if test is not None:
        (root / "TestSplit.txt").write_text(test)
    for seq, frame in frames:
        d = root / sequence_dirname(seq)
        d.mkdir(exist_ok=True)
        T = np.eye(4)
        T[:3, 3] = [frame, 0, 0]
        (d / f"{frame_stem(frame)}.pose.txt").write_text(format_pose(T))
        (d / f"{frame_stem(frame)}.color.png").write_bytes(b"c")
    return FolderScene(root, "chess")


def test_split_sequences(tmp_path):
    s = scene(tmp_path, train="sequence2\nsequence1\n", test="sequence3\n")
    assert s.split_sequences("train") == [2, 1] and s.split_sequences("test") == [3]
    with pytest.raises(ValueError, match=r"^split must be one of \['test', 'train'\], got 'val'$"):
        s.split_sequences("val")


def test_split_errors(tmp_path):
    s = scene(tmp_path, train="sequence1\nsequence2\n", test=None)
    with pytest.raises(
        DataError, match=r"^scene 'chess': missing split file .*chess/TestSplit.txt$"
    ):
        s.split_sequences("test")
    (s.path / "TestSplit.txt").write_text("sequence2\n")
    with pytest.raises(
        DataError,
        match=r"^scene 'chess': sequence\(s\) 2 listed in both "
        r".*TrainSplit.txt and .*TestSplit.txt: a test sequence must not be "
        "trained on$",
    ):
        s.split_sequences("train")
    (s.path / "TestSplit.txt").write_text("oops\n")
    with pytest.raises(DataError, match=r"^scene 'chess': .*TestSplit.txt: line 1: expected"):
        s.split_sequences("test")
    assert s.split_sequences("train") == [1, 2]  # the other file's problem is its own


def test_frames_listing_and_problems(tmp_path):
    s = scene(tmp_path, train="sequence1\nsequence4\n", test="sequence2\n")
    with pytest.raises(
        DataError,
        match=r"^scene 'chess': sequence 4 listed in TrainSplit.txt is "
        r"missing: .*chess/seq-04$",
    ):
        s.frames("train")
    problems = Problems("skip")
    listing = s.list_split("train", problems)
    assert [(r.seq, r.frame) for r in listing.records] == [(1, 0), (1, 1)]
    assert listing.sequences == [1, 4]
    assert [(e["seq"], e["file"]) for e in problems.entries] == [(4, "seq-04")]
    (s.path / "seq-02").mkdir()
    with pytest.raises(DataError, match=r"^scene 'chess': no frame-XXXXXX files in .*seq-02$"):
        s.sequence_frames(2, "test")


def test_records_and_first_record(tmp_path):
    s = scene(tmp_path, frames=((1, 3), (1, 1), (2, 0)))
    recs = s.sequence_frames(1, "train")
    assert [r.frame for r in recs] == [1, 3]
    assert recs[0].color == "seq-01/frame-000001.color.png" and recs[0].depth is None
    assert recs[0].stamp[1] == "-" and recs[0].stamp[0].startswith("1:")
    assert s.first_record() == recs[0]


def test_camera_pose(tmp_path):
    s = scene(tmp_path)
    rec = s.sequence_frames(1, "train")[1]
    assert np.array_equal(s.read_pose(rec)[:3, 3], [1.0, 0.0, 0.0])
    q, t = s.camera_pose(rec)
    assert q.tolist() == [1.0, 0.0, 0.0, 0.0] and t.tolist() == [1.0, 0.0, 0.0]
    assert q.dtype == np.float64


def test_bad_pose_files_name_the_file(tmp_path):
    s = scene(tmp_path)
    rec = s.sequence_frames(1, "train")[0]
    (s.path / rec.pose).write_text("1 2 3")
    with pytest.raises(
        DataError,
        match=r"^scene 'chess': .*seq-01/frame-000000.pose.txt: "
        "malformed pose file: expected 16 values, found 3$",
    ):
        s.camera_pose(rec)
    T = np.eye(4)
    T[:3, 3] = [0, 0, 5e4]
    (s.path / rec.pose).write_text(format_pose(T))
    with pytest.raises(
        DataError,
        match=r"^scene 'chess': .*frame-000000.pose.txt: translation "
        "0 0 50000 is more than",
    ):
        s.camera_pose(rec)
    (s.path / rec.pose).unlink()
    missing = FrameRecord("chess", "train", 1, 0, rec.color, None, None, rec.stamp)
    with pytest.raises(DataError, match=r"^scene 'chess': missing file .*frame-000000.pose.txt$"):
        s.camera_pose(missing)
