"""hgloc.evaluation.score_inputs: each input in its own convention, read once; bounds; scenes."""

from __future__ import annotations

import os
import threading

import pytest
import torch

from hgloc.core.errors import DataError
from hgloc.data.readers.posefile import scan_poses, write_poses
from hgloc.evaluation.score_inputs import (
    check_scene_names,
    input_convention,
    read_estimates,
    read_input,
)

# One camera rotated 90 deg about z at (1, 2, 3): camera-to-world as hgloc writes it.
S = 0.5**0.5
POSE = {"image": "seq-03/frame-000000.color.png", "q": [S, 0.0, 0.0, S], "t": [1.0, 2.0, 3.0]}


@pytest.mark.parametrize(
    "fmt, convention",
    [
        ("txt", "cam_to_world"),
        ("csv", "cam_to_world"),
        ("jsonl", "cam_to_world"),
        ("txt", "world_to_cam"),
    ],
)
def test_hgloc_files_are_read_in_their_own_convention(tmp_path, fmt, convention):
    # predictions.txt / localize --format poses (header), localize csv and jsonl are
    # camera-to-world; estimates.txt / --format visloc are the benchmark's world-to-camera.
    path = tmp_path / f"out.{fmt}"
    write_poses(path, [POSE], convention, fmt)
    (q, t) = read_estimates(path)["seq-03/frame-000000.color.png"]
    assert torch.allclose(torch.tensor(t), torch.tensor(POSE["t"]), atol=1e-9)
    assert torch.allclose(torch.tensor(q), torch.tensor(POSE["q"]), atol=1e-9)
    assert input_convention(scan_poses(path)) == convention


def test_a_headerless_list_of_other_names_needs_a_convention(tmp_path):
    plain = tmp_path / "poses.txt"
    plain.write_text("a.png 0.7071067812 0 0 0.7071067812 1 2 3\n")
    with pytest.raises(
        DataError,
        match=r"poses\.txt: a pose list without hgloc's header .* "
        "pass --convention cam_to_world or --convention world_to_cam",
    ):
        read_estimates(plain)
    assert read_estimates(plain, "cam_to_world")["a.png"][1] == [1.0, 2.0, 3.0]
    assert read_estimates(plain, "world_to_cam")["a.png"][1] != [1.0, 2.0, 3.0]
    old = tmp_path / "predictions.txt"  # an older hgloc eval's: camera-to-world, no header
    old.write_text("seq-03/frame-000000.color.png 1 0 0 0 1 2 3\n")
    with pytest.raises(DataError, match=r"predictions\.txt: a predictions\.txt without"):
        read_estimates(old)
    # A header wins over --convention: the file says what it holds.
    write_poses(old, [POSE])
    assert read_estimates(old, "world_to_cam")[POSE["image"]][1] == pytest.approx(POSE["t"])


def test_camera_centres_beyond_10_km_are_refused_naming_the_line(tmp_path):
    far = tmp_path / "far.txt"
    far.write_text(
        "seq-03/frame-000000.color.png 1 0 0 0 0 0 0\n"
        "seq-03/frame-000001.color.png 1 0 0 0 -20000 0 0\n"
    )
    with pytest.raises(
        DataError, match=r"far\.txt:2: camera centre 20000 -?0 -?0 is more than 10000 m"
    ):
        read_input(far)
    poses, _ = read_input(far, units_cm=1.0)  # centimetres: 200 m away, plausible
    assert poses["seq-03/frame-000001.color.png"][1] == [20000.0, 0.0, 0.0]


def test_names_of_another_scene_are_refused(tmp_path):
    path = tmp_path / "est.txt"
    path.write_text("heads/seq-03/frame-000000.color.png 1 0 0 0 0 0 0\n")
    rows = scan_poses(path)
    with pytest.raises(
        DataError,
        match=r"est\.txt: names frames of scene 'heads' .*not of "
        "'chess'",
    ):
        check_scene_names(path, rows, "chess")
    check_scene_names(path, rows, "heads")
    check_scene_names(path, rows, "myroom")  # not a known scene: nothing to compare
    path.write_text("/home/me/runs/seq-03/frame-000000.color.png 1 0 0 0 0 0 0\n")
    check_scene_names(path, scan_poses(path), "chess")  # 'runs' is no scene's name


def test_a_pipe_is_read_once(tmp_path):
    r, w = os.pipe()
    # More than a pipe's buffer (64 KiB): the writer blocks until the reader takes it all.
    text = "".join(f"seq-03/frame-{i:06d}.color.png 1 0 0 0 0 0 {i}\n" for i in range(2000))

    def feed():
        with os.fdopen(w, "w") as f:
            f.write(text)

    writer = threading.Thread(target=feed)
    writer.start()
    try:
        poses = read_estimates(f"/dev/fd/{r}")
    finally:
        writer.join(timeout=30)
        os.close(r)
    assert len(poses) == 2000
