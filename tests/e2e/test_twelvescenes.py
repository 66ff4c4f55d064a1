"""12-Scenes end to end through the command line: synth -> prepare -> train -> eval -> score,
and prepare --depth -> train --novel-views."""

from __future__ import annotations

import json

import pytest
import torch

from hgloc.cli.main import main
from hgloc.data.prepare.depth import scale_intrinsics
from hgloc.data.readers.sevenscenes.layout import parse_pose
from hgloc.geometry import matrix_to_pose
from hgloc.synth import synth_scene
from tests.helpers import train_cli

SCENE = "apt1-kitchen"


def _truth(room, path, frames: int) -> None:
    """Write the benchmark's ground truth of the first ``frames`` frames (the test split):
    ``name qw qx qy qz tx ty tz f``, world-to-camera."""
    lines = []
    for n in range(frames):
        name = f"data/frame-{n:06d}.color.jpg"
        T = parse_pose((room / f"data/frame-{n:06d}.pose.txt").read_text())
        q, t = matrix_to_pose(torch.linalg.inv(torch.from_numpy(T)))
        lines.append(" ".join([name, *(f"{v:.10f}" for v in [*q.tolist(), *t.tolist()]), "585"]))
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.slow
def test_twelvescenes_prepare_train_eval_score(tmp_path, capsys):
    raw, data, run, out = (tmp_path / n for n in ("raw", "data", "run", "eval"))
    assert (
        main(
            [
                "synth",
                str(raw),
                "--layout",
                "12scenes",
                "--scene",
                SCENE,
                "--frames",
                "3",
                "--train-seqs",
                "1,2",
                "--test-seqs",
                "3",
                "--progress",
                "off",
            ]
        )
        == 0
    )
    room = raw / "apt1" / "kitchen"
    assert (
        main(
            [
                "prepare",
                "--root",
                str(raw),
                "--format",
                "12scenes",
                "--out",
                str(data),
                "--workers",
                "0",
                "--image-size",
                "32",
                "--no-progress",
            ]
        )
        == 0
    )
    manifest = json.loads((data / SCENE / "manifest.json").read_text())
    assert manifest["dataset"] == "12scenes" and manifest["splits"]["test"]["frames"] == 3
    assert manifest["splits"]["train"]["frames"] == 5  # 6, less the frame with an INF pose
    assert [e["frame"] for e in manifest["skipped"]] == [3]
    assert manifest["source"]["intrinsics"]["color"]["width"] == 640
    assert main(train_cli(data, SCENE, run, "--epochs", "1")) == 0
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(run / "final.pt"),
                "--data",
                str(data),
                "--out",
                str(out),
                "--device",
                "cpu",
                "--progress",
                "off",
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["dataset"] == "12scenes" and summary["paper"] is None
    names = [
        line.split()[0]
        for line in (out / "estimates.txt").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    ]
    assert names == [f"data/frame-{n:06d}.color.jpg" for n in range(3)]
    truth = tmp_path / f"{SCENE}_test.txt"
    _truth(room, truth, 3)
    capsys.readouterr()
    report = tmp_path / "score.json"
    assert (
        main(["score", str(out / "estimates.txt"), "--truth", str(truth), "--json", str(report)])
        == 0
    )
    (row,) = json.loads(report.read_text())["rows"]
    assert row["frames"] == row["scored"] == 3 and row["missing"] == 0 and row["extra"] == 0
    assert "| estimates |" in capsys.readouterr().out


@pytest.mark.slow
def test_synthetic_room_depth_and_novel_views(tmp_path, capsys):
    """prepare --depth of a `synth --layout 12scenes` room takes the renderer's camera (its
    marker says synth) without --depth-camera, and trains with novel views; --depth-camera
    kinect is refused naming the room."""
    raw, data = tmp_path / "raw", tmp_path / "data"
    synth_scene(
        raw,
        scene=SCENE,
        layout="12scenes",
        train_seqs=(1, 2),
        test_seqs=(3,),
        frames=6,
        image_size=(48, 64),
        progress=False,
    )
    prepare = [
        "prepare",
        "--root",
        str(raw),
        "--workers",
        "0",
        "--image-size",
        "32",
        "--depth",
        "--no-progress",
    ]
    capsys.readouterr()
    assert main([*prepare, "--out", str(tmp_path / "x"), "--depth-camera", "kinect"]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"hgloc prepare: error: scene '{SCENE}': --depth-camera kinect is ")
    assert str(raw / "apt1" / "kitchen" / "info.txt") in err
    assert main([*prepare, "--out", str(data)]) == 0
    manifest = json.loads((data / SCENE / "manifest.json").read_text())
    block, color = manifest["depth"], manifest["source"]["intrinsics"]["color"]
    assert block["camera"] == "synth" and block["image_size"] == manifest["image_size"] == [32, 42]
    # The renderer's camera is the one info.txt gives, at the stored size.
    assert block["intrinsics"] == pytest.approx(scale_intrinsics(color, (48, 64), (32, 42)))
    run = tmp_path / "run"
    assert main(train_cli(data, SCENE, run, "--epochs", "1", "--novel-views", "0.5")) == 0
    assert json.loads((run / "config.json").read_text())["novel_views"] == 0.5
    assert (run / "final.pt").is_file()
