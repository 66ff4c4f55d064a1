"""TrainConfig: the paper's defaults, the resolved milestones and beta, hgloc train's options."""

from __future__ import annotations

import argparse
import dataclasses

import pytest

from hgloc.core.options import add_options, from_args
from hgloc.training.config import TrainConfig


def cfg(**kw) -> TrainConfig:
    return TrainConfig(data="d", scene="chess", out="o", **kw)


def test_paper_defaults():
    c = cfg()
    assert (c.epochs, c.batch_size, c.lr, c.lr_gamma, c.weight_decay) == (120, 40, 1e-3, 0.1, 1e-5)
    assert c.crop_size == (224, 224)
    assert c.model == "hourglasssum-pose" and c.model_options == {}
    assert c.loss == "beta" and c.encoder_weights == "imagenet"
    assert c.val == "none" and c.jitter is None and c.beta is None
    assert (c.resume, c.overwrite, c.compile, c.in_memory) == (False, False, False, False)


def test_required_fields():
    with pytest.raises(TypeError):
        TrainConfig(data="d", scene="s")  # no out


@pytest.mark.parametrize(("epochs", "want"), [(120, (50, 90)), (12, (5, 9)), (1, (1, 1))])
def test_milestones_scale_with_epochs(epochs, want):
    assert cfg(epochs=epochs).resolved_milestones() == want


def test_given_milestones_win():
    assert cfg(epochs=10, milestones=[3.0, 7]).resolved_milestones() == (3, 7)
    assert cfg(milestones=()).resolved_milestones() == ()


def test_a_given_beta_is_used_as_a_float():
    # (the default beta's source is being reworked: see the module; only a given value is
    # tested here)
    b = cfg(beta=7).resolved_beta()
    assert b == 7.0 and isinstance(b, float)


def test_the_default_beta_is_the_training_poses_not_the_papers_test_results():
    from hgloc.data.prepare.stats import FALLBACK_BETA

    assert cfg().beta_rule() == "training poses"
    assert cfg().resolved_beta({"default_beta": 1.7}) == 1.7  # hgloc prepare's, for 7-Scenes too
    assert cfg().resolved_beta() == FALLBACK_BETA  # no manifest at hand (the early checks)
    assert (
        dataclasses.replace(cfg(beta="paper"), scene="pumpkin").resolved_beta({"default_beta": 1.7})
        == 4.0
    )
    assert cfg(beta="paper").beta_rule() == "paper test results"
    assert cfg(beta=2.5).beta_rule() == "given"


def test_beta_paper_outside_7scenes_and_other_words_are_refused():
    from hgloc.core.errors import HglocError

    with pytest.raises(HglocError, match="--beta paper: the paper's values are for the 7-Scenes"):
        dataclasses.replace(cfg(beta="paper"), scene="smokeroom").resolved_beta()
    with pytest.raises(ValueError, match="beta must be a number, 'paper' or None"):
        cfg(beta="grid")


def test_the_beta_flag_takes_numbers_and_the_word_paper():
    from hgloc.training.config import parse_beta

    p = argparse.ArgumentParser()
    add_options(p, TrainConfig)
    base = ["--data", "d", "--scene", "chess", "--out", "o"]
    assert from_args(TrainConfig, p.parse_args([*base, "--beta", "2.5"])).beta == 2.5
    assert from_args(TrainConfig, p.parse_args([*base, "--beta", "Paper"])).beta == "paper"
    assert from_args(TrainConfig, p.parse_args(base)).beta is None
    with pytest.raises(argparse.ArgumentTypeError, match="a number or paper, got 'grid'"):
        parse_beta("grid")
    assert parse_beta("grid", ("paper", "grid")) == "grid"


@pytest.mark.parametrize(
    ("given", "mode"), [(True, "auto"), (False, "off"), (None, "off"), ("lines", "lines")]
)
def test_progress_of_old_config_files(given, mode):
    assert cfg(progress=given).progress == mode


def test_unknown_progress_mode():
    with pytest.raises(ValueError, match="unknown progress mode 'loud'"):
        cfg(progress="loud")


def test_round_trips_through_asdict():
    c = cfg(model_options={"head": "spp"}, milestones=(2, 3), epochs=4)
    assert TrainConfig(**dataclasses.asdict(c)) == c


def test_command_line():
    p = add_options(argparse.ArgumentParser(), TrainConfig)
    args = p.parse_args(
        [
            "--data",
            "d",
            "--scene",
            "s",
            "--out",
            "o",
            "--crop-size",
            "32x48",
            "--milestones",
            "3,5",
            "--no-progress",
            "--val",
            "auto",
            "--batch-size",
            "8",
        ]
    )
    c = from_args(TrainConfig, args)
    assert c.crop_size == (32, 48) and c.milestones == (3, 5) and c.batch_size == 8
    assert c.progress == "off" and c.val == "auto"
    dests = {a.dest for a in p._actions}
    assert "model_options" not in dests and "lr_gamma" not in dests  # API only
    with pytest.raises(SystemExit):
        p.parse_args(["--data", "d", "--scene", "s", "--out", "o", "--precision", "fp16"])


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"epochs": 0}, "--epochs must be at least 1"),
        ({"lr": -1.0}, "--lr must be a positive number"),
        ({"lr": float("nan")}, "--lr must be a positive number"),
        ({"workers": -1}, "--workers must be 0"),
        ({"milestones": (5, 2), "epochs": 8}, "strictly increasing epochs within 1..8"),
        ({"milestones": (2, 2), "epochs": 8}, "strictly increasing"),
        ({"milestones": (0, 3), "epochs": 8}, "within 1..8"),
        ({"milestones": (3, 9), "epochs": 8}, "within 1..8"),
    ],
)
def test_check_options_rejects_argument_errors(kw, message):
    with pytest.raises(ValueError, match=message):
        cfg(**kw).check_options()


def test_check_options_accepts_the_defaults_and_good_milestones():
    cfg().check_options()
    cfg(epochs=8, milestones=(2, 8)).check_options()
