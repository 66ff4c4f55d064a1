"""hgloc.training.divergence: non-finite losses stop a run and never leave a bad checkpoint."""

from __future__ import annotations

import json

import pytest
import torch

from hgloc.checkpoint import load_checkpoint, model_from_checkpoint
from hgloc.cli.main import main
from hgloc.core.errors import DivergenceError
from hgloc.training.train import train
from tests import helpers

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
