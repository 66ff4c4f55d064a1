"""7-Scenes extracted to folders: the scene folder test, reading in place, no symlink out."""

from __future__ import annotations

import os

import pytest

from hgloc.core.errors import DataError
from hgloc.data.readers.base import Problems
from hgloc.data.readers.sevenscenes.folders import FolderScene, is_scene_dir
from tests.data.scene_tree import FRAMES


def test_is_scene_dir(tmp_path):
    assert not is_scene_dir(tmp_path)
    (tmp_path / "TestSplit.txt").write_text("sequence1\n")
    assert is_scene_dir(tmp_path)
    assert not is_scene_dir(tmp_path / "nope")


def test_lists_the_written_scene(folder_root):
    s = FolderScene(folder_root / "chess", "chess")
    assert s.layout == "folder" and s.dataset == "7scenes"
    recs = s.list_split("train", Problems()).records
    assert [(r.seq, r.frame) for r in recs] == [(q, f) for q in (1, 2) for f in FRAMES[q]]
    r = recs[0]
    assert (r.color, r.depth, r.pose) == (
        "seq-01/frame-000000.color.png",
        "seq-01/frame-000000.depth.png",
        "seq-01/frame-000000.pose.txt",
    )
    st = (folder_root / "chess" / r.color).stat()
    assert r.stamp[0] == f"{st.st_size}:{st.st_mtime_ns}"
    assert s.read_color(r) == (folder_root / "chess" / r.color).read_bytes()
    assert s.read_color(r).startswith(b"\x89PNG")
    assert s.describe(r, "depth") == str(folder_root / "chess" / r.depth)
    assert s.describe(name="seq-01") == str(folder_root / "chess" / "seq-01")


def test_has_sequence(folder_root):
    s = FolderScene(folder_root / "chess", "chess")
    assert s.has_sequence(1) and s.has_sequence(3) and not s.has_sequence(4)


def test_symlink_out_of_the_scene_is_refused(folder_root, tmp_path):
    s = FolderScene(folder_root / "chess", "chess")
    rec = s.sequence_frames(1, "train")[0]
    outside = tmp_path / "outside.png"
    outside.write_bytes(b"secret")
    target = folder_root / "chess" / rec.color
    target.unlink()
    os.symlink(outside, target)
    with pytest.raises(
        DataError,
        match=r"^scene 'chess': .*frame-000000.color.png resolves to "
        r".*outside.png, outside ",
    ):
        s.read_color(rec)


def test_symlinked_split_file_out_of_the_scene(folder_root, tmp_path):
    (tmp_path / "split.txt").write_text("sequence1\n")
    split = folder_root / "chess" / "TrainSplit.txt"
    split.unlink()
    os.symlink(tmp_path / "split.txt", split)
    with pytest.raises(DataError, match="TrainSplit.txt resolves to .*split.txt, outside"):
        FolderScene(folder_root / "chess", "chess").split_sequences("train")


def test_unreadable_frame_names_the_file(folder_root):
    s = FolderScene(folder_root / "chess", "chess")
    rec = s.sequence_frames(1, "train")[0]
    (folder_root / "chess" / rec.color).unlink()
    with pytest.raises(DataError, match=r"^scene 'chess': cannot read .*frame-000000.color.png: "):
        s.read_color(rec)
