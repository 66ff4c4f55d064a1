"""The encoder registry: registration, plug-ins from HGLOC_PLUGINS, and ``hgloc train --encoder``
through eval, export and localize (the checkpoint rebuilds its encoder)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import torch

from hgloc.checkpoint import load_checkpoint
from hgloc.cli.main import main
from hgloc.models import ENCODERS, build_encoder, encoder_names, register_encoder
from hgloc.models import encoders as encoders_module
from tests.helpers import REPO, train_cli

pytestmark = pytest.mark.filterwarnings("ignore:.*encoder initialised randomly")


def test_the_torchvision_resnets_and_timm_are_registered():
    assert ["resnet18", "resnet34", "resnet50"] == [n for n in encoder_names() if "resnet" in n]
    assert "timm:NAME" in encoder_names()
    assert ENCODERS["resnet50"].channels == (256, 512, 1024, 2048)


def test_a_name_is_registered_once(monkeypatch):
    monkeypatch.setattr(encoders_module, "ENCODERS", dict(ENCODERS))
    with pytest.raises(ValueError, match="'resnet18' is already registered"):
        register_encoder("resnet18", "again")
    with pytest.raises(ValueError, match="not a plain name"):
        register_encoder("a:b", "prefixed names belong to families")


def test_a_registered_factory_is_what_build_encoder_returns(monkeypatch):
    monkeypatch.setattr(encoders_module, "ENCODERS", dict(ENCODERS))
    seen = []

    @register_encoder("echo", "records its arguments", channels=(8, 16, 32, 64))
    def echo(weights, warn):
        seen.append((weights, warn))
        return build_encoder("tiny-test", None, False)

    assert build_encoder("echo", "w.pth", False).out_channels == (8, 16, 32, 64)
    assert seen == [("w.pth", False)]


def test_hgloc_plugins_register_encoders_in_a_child_process():
    env = {**os.environ, "PYTHONPATH": str(REPO), "HGLOC_PLUGINS": "tests.models.tiny_encoder"}
    code = "from hgloc.models import encoder_names; print(encoder_names())"
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd="/"
    )
    assert proc.returncode == 0, proc.stderr
    assert "tiny-test" in proc.stdout


def test_a_plugin_that_cannot_be_imported_is_named(monkeypatch):
    monkeypatch.setenv("HGLOC_PLUGINS", "tests.models.tiny_encoder, no_such_plugin_module")
    with pytest.raises(ValueError, match="HGLOC_PLUGINS names 'no_such_plugin_module', which "):
        encoder_names()


@pytest.mark.parametrize("encoder", ["resnet18", "timm:test_resnet"])
def test_train_eval_export_localize_with_another_encoder(encoder, tiny_data, tmp_path, capsys):
    if encoder.startswith("timm:"):
        pytest.importorskip("timm")
    data, scene = tiny_data
    run = tmp_path / "run"
    argv = train_cli(data, scene, run, "--epochs", "1", "--encoder", encoder)
    assert main(argv) == 0
    ckpt = run / "final.pt"
    assert load_checkpoint(ckpt)["model_config"]["encoder"] == encoder
    common = ["--device", "cpu", "--progress", "off"]
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(ckpt),
                "--data",
                str(data),
                "--out",
                str(tmp_path / "eval"),
                *common,
            ]
        )
        == 0
    )
    assert json.loads((tmp_path / "eval" / "summary.json").read_text())["scene"] == scene
    assert main(["export", str(ckpt), "--out", str(tmp_path / "deploy"), "--formats", "pt2"]) == 0
    program = torch.export.load(tmp_path / "deploy" / "model.pt2").module()
    frame = sorted((data.parent / "raw" / scene / "seq-03").glob("*.color.png"))[0]
    capsys.readouterr()
    assert main(["localize", "--checkpoint", str(ckpt), *common, str(frame)]) == 0
    record = json.loads(capsys.readouterr().out.splitlines()[0])
    assert len(record["q"]) == 4 and len(record["t"]) == 3
    assert program is not None
