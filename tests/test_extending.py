"""docs/extending.md's examples run as written: a toy of every plug-in point."""

from __future__ import annotations

import json
import re

import pytest

from hgloc.cli.main import _parser
from hgloc.data.readers.formats import FORMATS, format_names
from hgloc.data.readers.registry import unregister_format
from hgloc.experiments.launch import LAUNCHERS
from hgloc.models import ENCODERS
from hgloc.models.registry import PRESETS
from hgloc.refine import FEATURES
from tests.helpers import REPO

GUIDE = REPO / "docs" / "extending.md"
_BLOCK = re.compile(r"```python\n(.*?)```", re.DOTALL)


def _prepare_format_choices() -> list[str]:
    """The ``--format`` choices of the ``hgloc prepare`` parser built now."""
    parser = _parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices["prepare"]
    return list(next(a for a in sub._actions if a.dest == "format").choices)


def _choices(command: str, dest: str) -> list[str]:
    """The choices of ``hgloc COMMAND``'s option ``dest`` in the parser built now."""
    parser = _parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    return list(next(a for a in sub._actions if a.dest == dest).choices)


def _train_launcher_choices() -> list[str]:
    """The ``--launcher`` choices of the ``hgloc train`` parser built now."""
    return _choices("train", "launcher")


@pytest.fixture
def guide_namespace(tmp_path, monkeypatch):
    """Run every python block of the guide in one namespace; undo its registrations."""
    before = (set(ENCODERS), set(PRESETS), format_names(), set(LAUNCHERS), set(FEATURES))
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    try:
        for block in _BLOCK.findall(GUIDE.read_text()):
            exec(compile(block, "docs/extending.md", "exec"), namespace)
        yield namespace
    finally:
        for name in set(ENCODERS) - before[0]:
            del ENCODERS[name]
        for name in set(PRESETS) - before[1]:
            del PRESETS[name]
        for name in set(format_names()) - set(before[2]):
            unregister_format(name)
        for name in set(LAUNCHERS) - before[3]:
            del LAUNCHERS[name]
        for name in set(FEATURES) - before[4]:
            del FEATURES[name]
    assert (set(ENCODERS), set(PRESETS), format_names(), set(LAUNCHERS), set(FEATURES)) == before


def test_the_guide_has_a_block_per_plug_in_point():
    text = GUIDE.read_text()
    for section in (
        "## An encoder",
        "## A head",
        "## A dataset format",
        "## A refinement method",
        "## A launcher",
    ):
        assert section in text
    assert len(_BLOCK.findall(text)) >= 5


def test_the_guide_registers_an_encoder_a_head_a_format_and_a_launcher(guide_namespace, tmp_path):
    ns = guide_namespace
    assert "toynet" in ENCODERS and "hourglassmax-pose" in PRESETS
    assert ns["model"].config["encoder"] == "toynet"
    assert "toycsv" in FORMATS and "toycsv" in _prepare_format_choices()
    manifest = json.loads(ns["manifest"].read_text())
    assert manifest["dataset"] == "toycsv" and manifest["scene"] == "desk"
    assert (manifest["splits"]["train"]["frames"], manifest["splits"]["test"]["frames"]) == (4, 2)
    assert ns["refined"].refined[0].reason == "accepted"
    assert LAUNCHERS["threads"] is ns["threads"] and "threads" in _train_launcher_choices()
    assert FEATURES["sift-strict"] is ns["StrictSift"] and len(ns["feats"]["keypoints"]) > 0
    assert "sift-strict" in _choices("eval", "features")


def test_the_registrations_are_gone_afterwards():
    assert "toycsv" not in FORMATS and "toycsv" not in _prepare_format_choices()
    assert "toynet" not in ENCODERS and "hourglassmax-pose" not in PRESETS
    assert "threads" not in LAUNCHERS and "threads" not in _train_launcher_choices()
    assert "sift-strict" not in FEATURES and "sift-strict" not in _choices("eval", "features")
