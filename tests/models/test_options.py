"""``hgloc train --fusion/--head/...``: the overrides of a preset's model options."""

from __future__ import annotations

import argparse

from hgloc.core.options import add_options, from_args
from hgloc.models.decoder import FUSIONS
from hgloc.models.heads import HEADS
from hgloc.models.options import ModelOverrides


def test_nothing_set_overrides_nothing():
    assert ModelOverrides().as_options() == {}


def test_only_set_values_are_returned():
    o = ModelOverrides(head="spp", spp_levels=(1, 2), dropout=0.0)
    assert o.as_options() == {"head": "spp", "spp_levels": (1, 2), "dropout": 0.0}


def test_parsed_from_the_command_line():
    p = add_options(argparse.ArgumentParser(), ModelOverrides)
    args = p.parse_args(["--fusion", "sum", "--spp-levels", "1,2,4", "--hidden", "64"])
    o = from_args(ModelOverrides, args)
    assert o.as_options() == {"fusion": "sum", "spp_levels": (1, 2, 4), "hidden": 64}
    assert from_args(ModelOverrides, p.parse_args([])).as_options() == {}


def test_choices_are_the_model_modules():
    p = add_options(argparse.ArgumentParser(), ModelOverrides)
    by_dest = {a.dest: a for a in p._actions}
    assert tuple(by_dest["fusion"].choices) == FUSIONS
    assert tuple(by_dest["head"].choices) == HEADS
    assert by_dest["dropout"].type is float and by_dest["hidden"].type is int
