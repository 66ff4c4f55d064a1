"""7-Scenes' official archives read in place: nested stored/deflated sequences, flat members."""

from __future__ import annotations

import zipfile

import pytest

from hgloc.core.errors import DataError
from hgloc.data.readers.base import Problems
from hgloc.data.readers.sevenscenes.folders import FolderScene
from hgloc.data.readers.sevenscenes.zips import ZipScene, is_scene_zip


def test_is_scene_zip(tmp_path, zip_root):
    assert is_scene_zip(zip_root / "chess.zip") is True
    (tmp_path / "bad.zip").write_bytes(b"junk")
    assert is_scene_zip(tmp_path / "bad.zip") is None
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as z:
        z.writestr("x/readme.txt", "")
    assert is_scene_zip(tmp_path / "other.zip") is False


def test_reads_the_same_frames_as_the_folder(zip_root, folder_root):
    with ZipScene(zip_root / "chess.zip", "chess") as z:
        folder = FolderScene(folder_root / "chess", "chess")
        assert z.layout == "zip" and z.prefix == "chess/"
        assert sorted(z.sequences) == [1, 2, 3]
        assert z.sequences[1] == "chess/seq-01.zip"
        for split in ("train", "test"):
            zr = z.list_split(split, Problems()).records
            fr = folder.list_split(split, Problems()).records
            assert [(r.seq, r.frame) for r in zr] == [(r.seq, r.frame) for r in fr]
            for a, b in zip(zr, fr):
                assert z.read_color(a) == folder.read_color(b)  # seq 3 is deflated
                assert (z.camera_pose(a)[1] == folder.camera_pose(b)[1]).all()
        rec = z.list_split("test", Problems()).records[0]
        assert z.describe(rec) == f"{zip_root / 'chess.zip'}:chess/seq-03.zip:{rec.color}"
        assert z.describe(name="TrainSplit.txt") == f"{zip_root / 'chess.zip'}:chess/TrainSplit.txt"
        assert len(rec.stamp[0].split(":")[1]) == 8  # size:crc32


def test_flat_sequence_inside_the_archive(tmp_path, folder_root):
    path = tmp_path / "chess.zip"
    with zipfile.ZipFile(path, "w") as z:
        for p in sorted((folder_root / "chess").rglob("*")):
            if p.is_file() and "seq-01" in p.parts or p.name.endswith("Split.txt"):
                z.write(p, f"chess/{p.relative_to(folder_root / 'chess')}")
    with ZipScene(path, "chess") as s:
        assert s.sequences == {1: None}
        recs = s.sequence_frames(1, "train")
        assert [r.frame for r in recs] == [0, 1, 2, 3]
        assert recs[0].color == "chess/seq-01/frame-000000.color.png"  # the member's name
        assert s.read_color(recs[0]) == (folder_root / recs[0].color).read_bytes()
        assert s.describe(recs[0]) == f"{path}:{recs[0].color}"
        problems = Problems("skip")
        s.list_split("train", problems)
        assert [e["seq"] for e in problems.entries] == [2]  # seq 2 not in this archive


def test_archive_without_split_files(tmp_path):
    with zipfile.ZipFile(tmp_path / "chess.zip", "w") as z:
        z.writestr("chess/seq-01/frame-000000.color.png", b"")
    with pytest.raises(
        DataError, match=r"chess.zip: no TrainSplit.txt or TestSplit.txt in the archive$"
    ):
        ZipScene(tmp_path / "chess.zip", "chess")


def test_unreadable_archive(tmp_path):
    (tmp_path / "chess.zip").write_bytes(b"junk")
    with pytest.raises(DataError, match=r"^scene 'chess': cannot open archive .*chess.zip: "):
        ZipScene(tmp_path / "chess.zip", "chess")


def test_missing_member_names_it(zip_root):
    with ZipScene(zip_root / "chess.zip", "chess") as s:
        rec = s.sequence_frames(1, "train")[0]
        gone = type(rec)(
            rec.scene,
            rec.split,
            rec.seq,
            99,
            "seq-01/frame-000099.color.png",
            None,
            None,
            rec.stamp,
        )
        with pytest.raises(
            DataError,
            match=r"^scene 'chess': cannot read .*chess.zip:chess/"
            r"seq-01.zip:seq-01/frame-000099.color.png: ",
        ):
            s.read_color(gone)
