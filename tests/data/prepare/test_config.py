"""PrepareConfig: strings become paths and lists, the old progress switch, the CLI options."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from hgloc.core.options import add_options, from_args
from hgloc.data.prepare.config import COMPRESSIONS, ON_ERROR, PrepareConfig


def test_defaults():
    c = PrepareConfig(out="o")
    assert c.out == Path("o") and c.root is None and c.scenes is None and c.format is None
    assert (c.frames_per_shard, c.compression, c.on_error, c.depth) == (1000, "none", "fail", False)
    assert c.image_size == 256 and c.workers is None and c.allow_upscale is True
    assert COMPRESSIONS == ("none", "lzf", "gzip") and ON_ERROR == ("fail", "skip")


def test_out_is_required_and_keywords_only():
    with pytest.raises(TypeError):
        PrepareConfig()
    with pytest.raises(TypeError):
        PrepareConfig("root", "out")


def test_strings_become_paths_and_lists():
    c = PrepareConfig(
        root="r", out="o", poses="p.txt", images="img", test_list="t.txt", scenes="chess, fire"
    )
    assert (c.root, c.out, c.poses, c.images, c.test_list) == (
        Path("r"),
        Path("o"),
        Path("p.txt"),
        Path("img"),
        Path("t.txt"),
    )
    assert c.scenes == ["chess", "fire"]
    assert PrepareConfig(out="o", scenes=("a",)).scenes == ["a"]


@pytest.mark.parametrize(("given", "mode"), [(True, "auto"), (False, "off"), ("bar", "bar")])
def test_progress(given, mode):
    assert PrepareConfig(out="o", progress=given).progress == mode


def test_command_line():
    p = add_options(argparse.ArgumentParser(), PrepareConfig)
    args = p.parse_args(
        [
            "--root",
            "r",
            "--out",
            "o",
            "--scenes",
            "a,b",
            "--no-progress",
            "--compression",
            "lzf",
            "--on-error",
            "skip",
            "--depth",
        ]
    )
    c = from_args(PrepareConfig, args)
    assert c.root == Path("r") and c.scenes == ["a", "b"] and c.progress == "off"
    assert (c.compression, c.on_error, c.depth) == ("lzf", "skip", True)
    assert "allow_upscale" not in {a.dest for a in p._actions}
    with pytest.raises(SystemExit):
        p.parse_args(["--out", "o", "--compression", "zstd"])
