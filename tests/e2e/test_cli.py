"""hgloc synth then hgloc prepare through the command line, end to end."""

from __future__ import annotations

import json

from hgloc.cli.main import main


def test_synth_then_prepare_cli(tmp_path, capsys):
    raw, data = tmp_path / "raw", tmp_path / "data"
    assert (
        main(
            [
                "synth",
                str(raw),
                "--scene",
                "clir",
                "--frames",
                "3",
                "--train-seqs",
                "1",
                "--test-seqs",
                "2",
            ]
        )
        == 0
    )
    assert (raw / "clir" / "seq-02" / "frame-000002.pose.txt").is_file()
    assert (
        main(["synth", str(raw), "--scene", "clir", "--frames", "3"]) == 1
    )  # exists: no silent overwrite
    assert "already exists" in capsys.readouterr().err
    assert (
        main(
            [
                "prepare",
                "--root",
                str(raw),
                "--out",
                str(data),
                "--workers",
                "0",
                "--image-size",
                "48",
                "--no-progress",
            ]
        )
        == 0
    )
    manifest = json.loads((data / "clir" / "manifest.json").read_text())
    assert manifest["splits"]["train"]["frames"] == 3 and min(manifest["image_size"]) == 48
    assert (
        main(
            ["prepare", "--root", str(raw), "--out", str(data), "--scenes", "nope", "--no-progress"]
        )
        == 1
    )
    assert "nope" in capsys.readouterr().err
