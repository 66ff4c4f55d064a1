"""Training fails loudly and early, and never leaves a checkpoint it should not."""

from __future__ import annotations

import json
import shutil

import helpers
import pytest
import torch

from hgloc.checkpoint import load_checkpoint, model_from_checkpoint
from hgloc.cli.main import main
from hgloc.errors import DivergenceError
from hgloc.training.train import train

_config = helpers.tiny_config
_cli = helpers.train_cli


def test_divergence_stops_and_keeps_the_last_good_checkpoint(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    run = train(_config(data, scene, tmp_path / "d", epochs=1))
    good = load_checkpoint(run / "last.pt")
    # Resume with an absurd learning rate: the next epoch diverges.
    code = main(_cli(data, scene, run, "--epochs", "3", "--lr", "1e20", "--resume"))
    err = capsys.readouterr().err
    assert code == 3
    assert "training diverged at epoch 2" in err and "--lr" in err and "--precision fp32" in err
    assert "last.pt (epoch 1) is the last good state" in err
    kept = load_checkpoint(run / "last.pt")
    assert kept["epoch"] == 1
    for k, v in good["model"].items():
        assert torch.equal(kept["model"][k], v)
    model_from_checkpoint(kept)  # loads, finite
    assert load_checkpoint(run / "final.pt")["epoch"] == 1  # the 1-epoch schedule's, untouched
    assert [
        json.loads(line)["epoch"] for line in (run / "metrics.jsonl").read_text().splitlines()
    ] == [1]
    # --resume with sane settings goes on from the last good state.
    assert main(_cli(data, scene, run, "--epochs", "2", "--resume")) == 0
    assert load_checkpoint(run / "final.pt")["epoch"] == 2


def test_divergence_in_the_first_epoch_writes_nothing(tiny_data, tmp_path):
    data, scene = tiny_data
    with pytest.raises(DivergenceError, match="none was written before"):
        train(_config(data, scene, tmp_path / "x", lr=1e20, epochs=1))
    assert not list((tmp_path / "x").glob("*.pt"))


def test_existing_run_needs_resume_or_overwrite(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    run = train(_config(data, scene, tmp_path / "r", epochs=1))
    before = (run / "last.pt").read_bytes()
    assert main(_cli(data, scene, run, "--epochs", "1")) == 1
    err = capsys.readouterr().err
    assert "already holds a run" in err and "--resume" in err and "--overwrite" in err
    assert (run / "last.pt").read_bytes() == before
    assert main(_cli(data, scene, run, "--epochs", "1", "--overwrite", "--seed", "5")) == 0
    assert json.loads((run / "config.json").read_text())["seed"] == 5
    assert main(_cli(data, scene, run, "--resume", "--overwrite")) == 1
    assert "exclude each other" in capsys.readouterr().err


def test_fail_before_work(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(_cli(data, scene, blocker / "run")) == 1
    assert "is a file, not a folder" in capsys.readouterr().err
    assert main(_cli(data, scene, blocker)) == 1
    assert "exists and is not a folder" in capsys.readouterr().err

    def shrunk(name, keep_test, keep_train):
        root = tmp_path / name
        shutil.copytree(data, root)
        manifest = json.loads((root / scene / "manifest.json").read_text())
        for split, keep in (("test", keep_test), ("train", keep_train)):
            if keep is not None:
                info = manifest["splits"][split]
                info["shards"], info["frames"] = [], 0
        (root / scene / "manifest.json").write_text(json.dumps(manifest))
        return root

    out = tmp_path / "out"
    assert main(_cli(shrunk("notest", 0, None), scene, out)) == 1
    assert "the test split has no frames" in capsys.readouterr().err
    assert main(_cli(shrunk("notrain", None, 0), scene, out)) == 1
    assert "the train split has no frames" in capsys.readouterr().err
    assert not out.exists()  # nothing written before the checks
