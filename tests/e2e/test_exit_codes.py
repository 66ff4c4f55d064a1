"""docs/troubleshooting.md's exit codes: each documented message/code pair of issue 22, run.

Argument errors exit 2, data and checkpoint errors 1; every argument error is found before
anything is written (the run folder stays absent).
"""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
import torch

from hgloc.checkpoint import load_checkpoint
from hgloc.cli.main import main
from tests.helpers import REPO, tiny_checkpoint

DOC = (REPO / "docs" / "troubleshooting.md").read_text()


def _documented(message: str, code: int) -> bool:
    """Whether the exit-code table has a row of ``code`` that quotes ``message``."""
    rows = [line for line in DOC.splitlines() if line.startswith(f"| {code} |")]
    return any(f"`{message}" in row for row in rows)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--epochs", "0"], "--epochs must be at least 1"),
        (["--lr", "-1"], "--lr must be a positive number"),
        (["--workers", "-1"], "--workers must be 0"),
        (["--milestones", "5,2", "--epochs", "8"], "--milestones 5,2 must be strictly increasing"),
        (["--milestones", "3,9", "--epochs", "8"], "--milestones 3,9 must be strictly increasing"),
        (["--val", "10%"], "--val '10%': expected none, auto or seq-N"),
    ],
)
def test_train_argument_errors_exit_2_before_the_run_folder(
    tiny_data, tmp_path, capsys, extra, message
):
    data, scene = tiny_data
    out = tmp_path / "run"
    argv = [
        "train",
        "--data",
        str(data),
        "--scene",
        scene,
        "--out",
        str(out),
        "--encoder-weights",
        "none",
        "--no-progress",
        *extra,
    ]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
    assert _documented(message.split(" ")[0], 2), message


@pytest.mark.parametrize("workers", ["-3", "1000"])
def test_prepare_workers_are_bounded(tmp_path, capsys, workers):
    argv = ["prepare", "--root", str(tmp_path), "--out", str(tmp_path / "o"), "--workers", workers]
    assert main(argv) == 2
    assert "--workers must be 0 (decode in-process) to 256 processes" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    assert _documented("prepare --workers", 2)


def test_recipe_jobs_and_gpus_are_checked(tmp_path):
    for extra, message in [
        (["--jobs", "-2"], "--jobs must be at least 1"),
        (["--gpus", "0,abc"], "--gpus '0,abc': expected comma-separated"),
    ]:
        done = subprocess.run(
            [
                sys.executable,
                "recipes/table1.py",
                "--data",
                str(tmp_path),
                "--out",
                str(tmp_path / "out"),
                *extra,
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
        )
        assert done.returncode == 2, done.stderr
        assert message in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "out").exists()
    assert _documented("--jobs -2", 2) and _documented("--gpus 0,abc", 2)


def test_checkpoint_with_zero_std_is_named(tiny_data, tmp_path, capsys):
    ckpt = tiny_checkpoint(tiny_data, tmp_path / "model.pt", epoch=0)
    c = load_checkpoint(ckpt)
    c["stats"] = {**c["stats"], "std": [0.0, 0.0, 0.0]}
    bad = tmp_path / "std0.pt"
    torch.save(c, bad)
    data, scene = tiny_data
    image = sorted((data.parent / "raw" / scene / "seq-03").glob("*.color.png"))[0]
    assert main(["localize", "--checkpoint", str(bad), "--device", "cpu", str(image)]) == 1
    err = capsys.readouterr().err
    assert f"{bad}: its normalisation stats are unusable" in err
    # eval and export read checkpoints through the same loader: the same named refusal.
    for cmd in (
        ["eval", "--checkpoint", str(bad), "--data", str(data), "--device", "cpu"],
        ["export", str(bad), "--out", str(tmp_path / "exported")],
    ):
        assert main(cmd) == 1, cmd
        assert f"{bad}: its normalisation stats are unusable" in capsys.readouterr().err
    assert _documented("CHECKPOINT: its normalisation stats are unusable", 1)


def test_encoder_weights_refusal_names_the_file_without_torchs_advice(tiny_data, tmp_path, capsys):
    weights = tmp_path / "evil.pt"
    torch.save({"conv1.weight": torch.zeros(1), "extra": re.compile("x")}, weights)
    data, scene = tiny_data
    out = tmp_path / "run"
    argv = [
        "train",
        "--data",
        str(data),
        "--scene",
        scene,
        "--out",
        str(out),
        "--encoder-weights",
        str(weights),
        "--no-progress",
        "--workers",
        "0",
        "--crop-size",
        "32",
        "--batch-size",
        "8",
        "--head",
        "spp",
    ]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert f"encoder weights {weights}: holds objects other than tensors" in err
    assert "weights_only" not in err
    assert _documented("encoder weights FILE: holds objects other than tensors", 1)


def test_export_input_size_is_bounded(tmp_path, capsys):
    argv = [
        "export",
        str(tmp_path / "m.pt"),
        "--out",
        str(tmp_path / "o"),
        "--input-size",
        "5000x5000",
    ]
    assert main(argv) == 2
    assert "--input-size 5000x5000: each side must be at most 4096" in capsys.readouterr().err
    assert _documented("--input-size 5000x5000", 2)
