"""pGT files (SfM / D-SLAM pseudo ground truth of 7-Scenes): strict reading, inversion, paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hgloc.core.errors import DataError
from hgloc.data.readers.pgt import find_pgt_file, format_pgt_line, read_pgt
from hgloc.geometry import matrix_to_pose
from hgloc.synth import synth_scene
from tests.helpers import write_pgt_files


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("pgt")
    synth_scene(
        root / "raw",
        scene="room",
        train_seqs=(1,),
        test_seqs=(2,),
        frames=4,
        seed=0,
        image_size=(24, 32),
        progress=False,
    )
    return root / "raw" / "room"


def test_pgt_file_of_a_synthetic_scene_round_trips_to_its_poses(scene, tmp_path):
    written = write_pgt_files(scene, tmp_path, focal=525.5)
    table = {**read_pgt(tmp_path / "room_train.txt"), **read_pgt(tmp_path / "room_test.txt")}
    assert sorted(table) == sorted(written) and len(table) == 8
    for key, T in written.items():
        q, t = matrix_to_pose(torch.from_numpy(T))
        row = table[key]
        assert np.allclose(row.t, t.numpy(), atol=1e-6)
        assert np.allclose(row.q, q.numpy(), atol=1e-6) and row.q[0] >= 0
        assert row.f == 525.5 and row.name == f"seq-{key[0]:02d}/frame-{key[1]:06d}.color.png"
    # The file holds world-to-camera: its translation is not the camera centre.
    line = (tmp_path / "room_test.txt").read_text().splitlines()[0].split()
    seq, frame = int(line[0][4:6]), int(line[0][13:19])
    assert not np.allclose([float(v) for v in line[5:8]], written[seq, frame][:3, 3], atol=1e-3)


def test_worked_example_one_line_inverted(tmp_path):
    # docs/data-format.md: 90 deg about world z, centre (1, 2, 1.5).
    s = math.sqrt(0.5)
    path = tmp_path / "chess_test.txt"
    path.write_text(f"seq-03/frame-000844.color.png {s} 0 0 {-s} -2 1 -1.5 525.0\r\n")
    row = read_pgt(path)[3, 844]
    assert np.allclose(row.q, [s, 0, 0, s], atol=1e-9)
    assert np.allclose(row.t, [1, 2, 1.5], atol=1e-9) and row.line == 1
    assert format_pgt_line(3, 844, row.q, row.t, 525).split()[1:] == [
        repr(round(s, 10)),
        "0.0",
        "0.0",
        repr(round(-s, 10)),
        "-2.0",
        "1.0",
        "-1.5",
        "525.0",
    ]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("seq-01/frame-000000.color.png 1 0 0 0 0 0 0\n", r"x\.txt:1: expected 9 columns"),
        ("frame-000000.png 1 0 0 0 0 0 0 525\n", r"x\.txt:1: expected a name like"),
        ("\nseq-01/frame-000000.color.png 2 0 0 0 0 0 0 525\n", r"x\.txt:2: quaternion norm"),
        ("seq-01/frame-000000.color.png 1 0 0 0 0 nan 0 525\n", r"x\.txt:1: ty is not finite"),
        ("seq-01/frame-000000.color.png 1 0 0 0 0 0 0 0\n", r"x\.txt:1: focal length"),
        (
            "seq-01/frame-000000.color.png 1 0 0 0 0 0 0 525\n# c\n"
            "seq-01/frame-000000.color.png 1 0 0 0 0 0 0 525\n",
            r"x\.txt:3: .*twice .*line 1",
        ),
    ],
)
def test_bad_lines_name_file_and_line(tmp_path, text, match):
    (tmp_path / "x.txt").write_text(text)
    with pytest.raises(DataError, match=match):
        read_pgt(tmp_path / "x.txt")


def test_find_pgt_file_in_either_layout(tmp_path):
    repo = tmp_path / "pgt" / "sfm" / "7scenes"
    repo.mkdir(parents=True)
    (repo / "chess_train.txt").write_text("")
    assert (
        find_pgt_file(tmp_path / "pgt", "sfm", "chess", "train", True) == repo / "chess_train.txt"
    )
    (tmp_path / "flat").mkdir()
    (tmp_path / "flat" / "chess_test.txt").write_text("")
    assert find_pgt_file(tmp_path / "flat", "sfm", "chess", "test", True).parent.name == "flat"
    with pytest.raises(DataError, match=r"no dslam pGT file .*tried .*dslam/7scenes/chess_test"):
        find_pgt_file(tmp_path / "flat", "dslam", "chess", "test", False)
    with pytest.raises(DataError, match="pGT file not found"):
        read_pgt(tmp_path / "none.txt")
