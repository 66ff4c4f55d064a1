"""hgloc.training.train: checks before any work, existing runs, resume refusals."""

from __future__ import annotations

import json
import shutil

import pytest

from hgloc.cli.main import main
from hgloc.errors import CheckpointError
from hgloc.training.config import TrainConfig
from hgloc.training.train import train
from tests import helpers

SMALL = {"head": "spp", "hidden": 128, "spp_levels": [1, 2]}


def _config(data, scene, out, **kw) -> TrainConfig:
    base = dict(
        data=str(data), scene=scene, out=str(out), model="hourglasssum-pose", model_options=SMALL,
        encoder_weights=None, crop_size=(32, 32), batch_size=8, epochs=2, workers=0,
        eval_every=0, progress=False, seed=1,
    )  # fmt: skip
    base.update(kw)
    return TrainConfig(**base)


def _records(run):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_resume_rejects_other_model(tiny_data, tmp_path):
    data, scene = tiny_data
    train(_config(data, scene, tmp_path / "r", epochs=1))
    code = main([
        "train", "--data", str(data), "--scene", scene, "--out", str(tmp_path / "r"), "--model", "hourglass-pose",
        "--head", "spp", "--hidden", "128", "--encoder-weights", "none", "--crop-size", "32", "--epochs", "2",
        "--batch-size", "8", "--workers", "0", "--resume", "--no-progress",
    ])  # fmt: skip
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
    assert main(["train", "--data", str(broken), "--scene", scene, "--out", str(tmp_path / "y"),
                 "--encoder-weights", "none", "--no-progress"]) == 1  # fmt: skip
    assert ".h5" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["train", "--data", str(data)])
    assert exc.value.code == 2


def test_bad_settings_are_clear_errors(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    base = ["train", "--data", str(data), "--scene", scene, "--out", str(tmp_path / "x"), "--encoder-weights",
            "none", "--head", "spp", "--workers", "0", "--no-progress"]  # fmt: skip
    for extra, message in [
        (["--crop-size", "64"], "larger than the prepared images"),
        (["--crop-size", "32", "--batch-size", "1"], "BatchNorm needs at least 2"),
        (["--crop-size", "32", "--beta", "0"], "--beta must be positive"),
    ]:
        assert main([*base, *extra]) == 1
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


def test_a_scene_with_one_training_frame_fails_before_any_file(tmp_path, capsys):
    from hgloc.data.prepare.config import PrepareConfig
    from hgloc.data.prepare.pipeline import prepare
    from hgloc.synth import synth_scene

    synth_scene(tmp_path / "raw", scene="one", train_seqs=(1,), test_seqs=(2,), frames=1,
                seed=0, image_size=(48, 64), progress=False)  # fmt: skip
    prepare(
        PrepareConfig(
            root=tmp_path / "raw", out=tmp_path / "data", workers=0, image_size=32, progress=False
        )
    )
    out = tmp_path / "run"
    code = main(["train", "--data", str(tmp_path / "data"), "--scene", "one", "--out", str(out),
                 "--encoder-weights", "none", "--head", "spp", "--crop-size", "32",
                 "--batch-size", "8", "--workers", "0", "--no-progress"])  # fmt: skip
    assert code == 1
    assert "1 training frame(s)" in capsys.readouterr().err
    assert not out.exists()
