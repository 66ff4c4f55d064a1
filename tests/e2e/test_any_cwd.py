"""Self-contained checkpoints: a run trained with relative paths in one folder is exported,
localized and evaluated from another folder, after its data has moved."""

from __future__ import annotations

import json
import shutil

from hgloc.checkpoint import DATA_KEYS, load_checkpoint
from hgloc.cli.main import main
from hgloc.data.prepare.schema import load_manifest
from hgloc.training.train import train
from tests.helpers import tiny_config


def test_a_run_trained_with_relative_paths_works_from_another_folder(
    tiny_data, tmp_path, monkeypatch
):
    data, scene = tiny_data
    a, b = tmp_path / "A", tmp_path / "B"
    shutil.copytree(data, a / "data")
    b.mkdir()
    monkeypatch.chdir(a)
    train(tiny_config("data", scene, "run", epochs=1))
    config = json.loads((a / "run" / "config.json").read_text())
    assert config["data"] == str((a / "data").resolve())
    assert config["out"] == str((a / "run").resolve())
    manifest = load_manifest(a / "data", scene)
    for name in ("final.pt", "last.pt"):
        ckpt = load_checkpoint(a / "run" / name)
        assert set(DATA_KEYS) <= ckpt.keys() and ckpt["train_config"]["data"] == config["data"]
        assert ckpt["source_image_size"] == manifest["source_image_size"] == [48, 64]
        assert ckpt["shard_image_size"] == manifest["image_size"]
        assert (ckpt["units"], ckpt["pose_source"], ckpt["intrinsics"]) == ("m", "original", None)
    # The data moves away and the commands run elsewhere: the checkpoint is enough.
    (a / "data").rename(tmp_path / "moved")
    monkeypatch.chdir(b)
    checkpoint = "../A/run/final.pt"
    assert main(["export", checkpoint, "--out", "deploy", "--formats", "pt2"]) == 0
    info = json.loads((b / "deploy" / "model.json").read_text())
    assert (info["input"]["height"], info["input"]["width"]) == (48, 64)
    assert info["input"]["size_from"] == f"{checkpoint} (source_image_size)"
    frame = sorted((data.parent / "raw" / scene / "seq-03").glob("*.color.png"))[0]
    shutil.copy(frame, b / "frame.color.png")
    assert (
        main(
            [
                "localize",
                "--checkpoint",
                checkpoint,
                "--device",
                "cpu",
                "--progress",
                "off",
                "frame.color.png",
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                checkpoint,
                "--data",
                "../moved",
                "--out",
                "eval",
                "--device",
                "cpu",
                "--progress",
                "off",
            ]
        )
        == 0
    )
    summary = json.loads((b / "eval" / "summary.json").read_text())
    assert summary["scene"] == scene and summary["units"] == "m"
