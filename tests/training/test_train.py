"""hgloc.training.train: checks before any work, existing runs, resume refusals."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
from pathlib import Path

import pytest

import hgloc.training.train as train_module
from hgloc.checkpoint import atomic_save, load_checkpoint
from hgloc.cli.main import main
from hgloc.core.errors import CheckpointError, HglocError, Preempted
from hgloc.training.train import train
from tests import helpers

_config = helpers.small_config
_records = helpers.metrics_records


def test_resume_rejects_other_model(tiny_data, tmp_path):
    data, scene = tiny_data
    train(_config(data, scene, tmp_path / "r", epochs=1))
    code = main(
        [
            "train",
            "--data",
            str(data),
            "--scene",
            scene,
            "--out",
            str(tmp_path / "r"),
            "--model",
            "hourglass-pose",
            "--head",
            "spp",
            "--hidden",
            "128",
            "--encoder-weights",
            "none",
            "--crop-size",
            "32",
            "--epochs",
            "2",
            "--batch-size",
            "8",
            "--workers",
            "0",
            "--resume",
            "--no-progress",
        ]
    )
    assert code == 1


def test_bad_scene_and_missing_shards(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    args = [
        "train",
        "--data",
        str(data),
        "--out",
        str(tmp_path / "x"),
        "--encoder-weights",
        "none",
        "--no-progress",
    ]
    assert main([*args, "--scene", "nosuchscene"]) == 1
    assert "nosuchscene" in capsys.readouterr().err
    broken = tmp_path / "broken"
    (broken / scene).mkdir(parents=True)
    (broken / scene / "manifest.json").write_text((data / scene / "manifest.json").read_text())
    assert (
        main(
            [
                "train",
                "--data",
                str(broken),
                "--scene",
                scene,
                "--out",
                str(tmp_path / "y"),
                "--encoder-weights",
                "none",
                "--no-progress",
            ]
        )
        == 1
    )
    assert ".h5" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["train", "--data", str(data)])
    assert exc.value.code == 2


def test_bad_settings_are_clear_errors(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    base = [
        "train",
        "--data",
        str(data),
        "--scene",
        scene,
        "--out",
        str(tmp_path / "x"),
        "--encoder-weights",
        "none",
        "--head",
        "spp",
        "--workers",
        "0",
        "--no-progress",
    ]
    for extra, message, code in [
        (["--crop-size", "64"], "larger than the prepared images", 1),  # found in the data
        (["--crop-size", "32", "--batch-size", "1"], "BatchNorm needs at least 2", 2),
        (["--crop-size", "32", "--beta", "0"], "--beta must be positive", 2),
    ]:
        assert main([*base, *extra]) == code
        assert message in capsys.readouterr().err
    assert not (tmp_path / "x" / "config.json").exists()


def test_resume_with_other_loss_and_torn_metrics(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    run = train(_config(data, scene, tmp_path / "r", epochs=1))
    with open(run / "metrics.jsonl", "a") as f:
        f.write('{"epoch": 2, "lo')  # a line cut short by a kill
    resumed = train(_config(data, scene, tmp_path / "r", epochs=2, resume=True))
    assert [r["epoch"] for r in _records(resumed)] == [1, 2]
    with pytest.raises(CheckpointError, match="--loss beta"):
        train(_config(data, scene, tmp_path / "r", epochs=3, resume=True, loss="learned"))


_train_failures_config = helpers.tiny_config


_cli = helpers.train_cli


def test_existing_run_needs_resume_or_overwrite(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    run = train(_train_failures_config(data, scene, tmp_path / "r", epochs=1))
    before = (run / "last.pt").read_bytes()
    assert main(_cli(data, scene, run, "--epochs", "1")) == 1
    err = capsys.readouterr().err
    assert "already holds a run" in err and "--resume" in err and "--overwrite" in err
    assert (run / "last.pt").read_bytes() == before
    assert main(_cli(data, scene, run, "--epochs", "1", "--overwrite", "--seed", "5")) == 0
    assert json.loads((run / "config.json").read_text())["seed"] == 5
    assert main(_cli(data, scene, run, "--resume", "--overwrite")) == 2  # a usage error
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


def test_a_scene_with_one_training_frame_fails_before_any_file(tmp_path, capsys):
    from hgloc.data.prepare.config import PrepareConfig
    from hgloc.data.prepare.pipeline import prepare
    from hgloc.synth import synth_scene

    synth_scene(
        tmp_path / "raw",
        scene="one",
        train_seqs=(1,),
        test_seqs=(2,),
        frames=1,
        seed=0,
        image_size=(48, 64),
        progress=False,
    )
    prepare(
        PrepareConfig(
            root=tmp_path / "raw", out=tmp_path / "data", workers=0, image_size=32, progress=False
        )
    )
    out = tmp_path / "run"
    code = main(
        [
            "train",
            "--data",
            str(tmp_path / "data"),
            "--scene",
            "one",
            "--out",
            str(out),
            "--encoder-weights",
            "none",
            "--head",
            "spp",
            "--crop-size",
            "32",
            "--batch-size",
            "8",
            "--workers",
            "0",
            "--no-progress",
        ]
    )
    assert code == 1
    assert "1 training frame(s)" in capsys.readouterr().err
    assert not out.exists()


# -- a mid-epoch resume: the same data, scene, batch and seed, or nothing is written --------


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def stopped(tiny_data, tmp_path_factory) -> Path:
    """A 2-epoch tiny run stopped by SIGTERM at epoch 1, step 2/3 (read-only: copy it)."""
    data, scene = tiny_data
    out = tmp_path_factory.mktemp("stopped") / "run"
    forward, calls = train_module.TrainAugment.forward, [0]

    def signal_at_step_2(self, x):
        calls[0] += 1
        if calls[0] == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return forward(self, x)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(train_module.TrainAugment, "forward", signal_at_step_2)
        with pytest.raises(Preempted, match="at epoch 1, step 2/3"):
            train(helpers.tiny_config(data, scene, out))
    return out


@pytest.fixture(scope="module")
def other_data(tiny_data, tmp_path_factory) -> Path:
    """The tiny scene with other statistics in its manifest: other data to train on."""
    data, scene = tiny_data
    other = tmp_path_factory.mktemp("other") / "data"
    shutil.copytree(data, other)
    manifest = json.loads((other / scene / "manifest.json").read_text())
    manifest["mean"] = [v + 0.01 for v in manifest["mean"]]
    (other / scene / "manifest.json").write_text(json.dumps(manifest))
    return other


def test_the_stopped_last_pt_records_the_data_fingerprint(stopped):
    ckpt = load_checkpoint(stopped / "last.pt")
    assert ckpt["position"]["step"] == 2 and len(ckpt["data_fingerprint"]) == 16


def test_mid_epoch_resume_on_other_data_is_refused_and_writes_nothing(
    tiny_data, stopped, other_data, capsys
):
    _, scene = tiny_data
    before = _snapshot(stopped)
    with pytest.raises(CheckpointError) as exc:
        train(helpers.tiny_config(other_data, scene, stopped, resume=True))
    message = str(exc.value)
    assert "stopped in the middle of epoch 1 (step 2/3) of a run with data " in message
    assert f"not data {other_data.resolve()} (fingerprint " in message
    # The command line: train --resume --data OTHER.
    assert main(helpers.train_cli(other_data, scene, stopped, "--epochs", "2", "--resume")) == 1
    assert "continuing it exactly needs the same, not data" in capsys.readouterr().err
    assert _snapshot(stopped) == before


def test_mid_epoch_resume_names_every_difference(tiny_data, stopped, tmp_path):
    data, scene = tiny_data
    renamed = tmp_path / "data"
    shutil.copytree(data / scene, renamed / "otherroom")  # the same frames, another name
    before = _snapshot(stopped)
    config = helpers.tiny_config(renamed, "otherroom", stopped, resume=True, batch_size=4, seed=3)
    with pytest.raises(CheckpointError) as exc:
        train(config)
    assert (
        "of a run with --batch-size 8, --seed 0, --scene tinyroom; continuing it exactly needs "
        "the same, not --batch-size 4, --seed 3, --scene otherroom"
    ) in str(exc.value)
    assert _snapshot(stopped) == before


def test_mid_epoch_resume_on_a_copy_of_the_data_continues(tiny_data, stopped, tmp_path):
    data, scene = tiny_data
    shutil.copytree(data, tmp_path / "copy")  # moved data: the same fingerprint
    run = tmp_path / "run"
    shutil.copytree(stopped, run)
    train(helpers.tiny_config(tmp_path / "copy", scene, run, resume=True))
    assert load_checkpoint(run / "final.pt")["epoch"] == 2


def test_a_last_pt_without_a_fingerprint_is_not_checked_for_it(
    tiny_data, stopped, other_data, tmp_path
):
    _, scene = tiny_data
    run = tmp_path / "run"
    shutil.copytree(stopped, run)
    ckpt = load_checkpoint(run / "last.pt")
    del ckpt["data_fingerprint"]  # as written before checkpoints carried it
    atomic_save(ckpt, run / "last.pt")
    train(helpers.tiny_config(other_data, scene, run, resume=True))
    assert load_checkpoint(run / "final.pt")["epoch"] == 2


class _Split:
    """What _resolve_beta reads of the training split: its manifest and poses."""

    def __init__(self, manifest, poses=None):
        self.manifest, self._poses = manifest, poses

    def poses(self):
        return self._poses


def test_beta_resolution_and_its_source():
    import torch

    from hgloc.data.prepare.stats import default_beta_from_poses

    c = _config("d", "chess", "o")
    seven = {"dataset": "7scenes", "default_beta": 1.9}
    assert train_module._resolve_beta(c, _Split(seven))[0].beta == 1.9
    assert train_module._resolve_beta(c, _Split(seven))[1] == "training poses"
    paper = train_module._resolve_beta(_config("d", "chess", "o", beta="paper"), _Split(seven))
    assert (paper[0].beta, paper[1]) == (3.0, "paper test results")
    given = train_module._resolve_beta(_config("d", "chess", "o", beta=5), _Split(seven))
    assert (given[0].beta, given[1]) == (5.0, "given")
    # A manifest from before default_beta: the same rule, from the training split's poses.
    q = torch.nn.functional.normalize(torch.randn(20, 4), dim=1)
    t = torch.randn(20, 3)
    old = train_module._resolve_beta(c, _Split({"dataset": "7scenes"}, (q, t)))
    assert old == (
        dataclasses.replace(c, beta=default_beta_from_poses(q.numpy(), t.numpy())),
        "training poses",
    )
    with pytest.raises(HglocError, match="--beta paper: the paper's values are for 7-Scenes"):
        train_module._resolve_beta(
            _config("d", "chess", "o", beta="paper"), _Split({"dataset": "cambridge"})
        )
