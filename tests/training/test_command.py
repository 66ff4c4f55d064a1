"""hgloc.training.command: a TrainConfig as the hgloc train command line."""

from __future__ import annotations

import dataclasses

import pytest

from hgloc.training.command import resume_command, train_argv
from hgloc.training.config import TrainConfig


def test_train_argv_rebuilds_the_configuration():
    config = TrainConfig(
        data="d",
        scene="chess",
        out="runs/a b",
        model="hourglass-pose",
        epochs=7,
        milestones=(3, 5),
        lr=3e-4,
        batch_size=8,
        beta=2.5,
        loss="learned",
        encoder_weights=None,
        crop_size=(32, 48),
        jitter=0.2,
        device="cpu",
        precision="tf32",
        workers=0,
        in_memory=True,
        seed=4,
        val="auto",
        monitor_test=True,
        eval_every=0,
        save_every_min=float("inf"),
        save_every=3,
        compile=True,
        progress=False,
        model_options={"head": "spp", "hidden": 64, "spp_levels": [1, 2], "dropout": 0.1},
    )
    argv = train_argv(config)
    assert argv[argv.index("--crop-size") + 1] == "32x48"
    # progress=False (the 0.1 bool) is the mode "off": one flag for every command.
    assert argv[argv.index("--progress") + 1] == "off"
    assert "--in-memory" in argv and "--resume" not in argv
    from hgloc.cli.main import _parser
    from hgloc.core.options import from_args
    from hgloc.models.options import ModelOverrides

    args = _parser().parse_args(["train", *argv])
    back = from_args(TrainConfig, args, model_options=from_args(ModelOverrides, args).as_options())
    assert back.encoder_weights == "none"
    assert dataclasses.replace(back, encoder_weights=None, model_options={}) == dataclasses.replace(
        config, model_options={}
    )
    assert back.model_options == {"head": "spp", "hidden": 64, "spp_levels": (1, 2), "dropout": 0.1}
    assert train_argv(TrainConfig(data="d", scene="s", out="o")) == [
        "--data",
        "d",
        "--scene",
        "s",
        "--out",
        "o",
    ]
    cmd = resume_command(dataclasses.replace(config, overwrite=False))
    assert cmd.startswith("hgloc train --data d --scene chess --out 'runs/a b' ") and cmd.endswith(
        "--resume --progress off --head spp --spp-levels 1,2 --hidden 64 --dropout 0.1"
    )
    assert resume_command(config, world=4).startswith("torchrun --nproc-per-node 4 -m hgloc train ")
    with pytest.raises(ValueError, match="no 'hgloc train' flag"):
        train_argv(dataclasses.replace(config, model_options={"widths": 3}))


def test_beta_paper_travels_to_the_jobs_children():
    argv = train_argv(TrainConfig(data="d", scene="chess", out="o", beta="paper"))
    assert argv[argv.index("--beta") + 1] == "paper"
