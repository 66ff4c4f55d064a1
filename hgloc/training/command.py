"""A training configuration as the ``hgloc train`` command line that rebuilds it exactly.

:func:`train_argv` is what ``--jobs`` launches for each child (:mod:`hgloc.experiments.jobs`),
:func:`resume_command` what a preempted run prints. It lives beside ``TrainConfig`` rather than
in :mod:`hgloc.cli`: the training loop and the experiments' job runner, both below the CLI,
need it.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
from pathlib import Path

from hgloc.core.options import add_options, from_args, parse_size
from hgloc.models.options import ModelOverrides
from hgloc.training.config import TrainConfig

__all__ = ["resume_command", "train_argv"]


def _text(value) -> str:
    if value is None:
        return "none"
    if isinstance(value, (list, tuple)):
        return ",".join(_text(v) for v in value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _flags(cls, values: dict) -> list[str]:
    """The flags that make ``hgloc train``'s parser produce ``values`` for ``cls``'s fields."""
    argv = []
    for f in dataclasses.fields(cls):
        meta = f.metadata
        if not meta.get("cli", False) or f.name not in values:
            continue
        value = values[f.name]
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = dataclasses.MISSING
        if default is not dataclasses.MISSING and _norm(value) == _norm(default):
            continue
        name = f.name.replace("_", "-")
        if isinstance(default, bool):
            argv.append(meta["flag"] or (f"--no-{name}" if default else f"--{name}"))
        elif meta["parse"] is parse_size:
            argv += [meta["flag"] or f"--{name}", "x".join(str(v) for v in value)]
        else:
            argv += [meta["flag"] or f"--{name}", _text(value)]
    return argv


def _norm(value):
    if isinstance(value, (list, tuple)):
        return tuple(_norm(v) for v in value)
    if isinstance(value, dict):
        return {k: _norm(v) for k, v in value.items()}
    if isinstance(value, Path):
        return str(value)
    return value


def _comparable(config) -> dict:
    values = _norm(dataclasses.asdict(config))
    weights = values.get("encoder_weights")
    if weights is None or str(weights).lower() == "none":
        values["encoder_weights"] = None  # "none" on the command line is None in Python
    return values


def train_argv(config) -> list[str]:
    """Return the ``hgloc train`` arguments that rebuild ``config`` (a TrainConfig) exactly.

    Every setting that differs from its default becomes a flag, the model options become
    the model-override flags (``--head``, ``--hidden``, ...). The result is parsed back with
    ``hgloc train``'s own options and compared with ``config``.

    Args:
        config: the :class:`~hgloc.training.config.TrainConfig` to rebuild.

    Raises:
        ValueError: a setting has no flag (a model option the command line does not take,
            or one only the Python API sets).
    """
    values = dataclasses.asdict(config)
    options = dict(values.pop("model_options") or {})
    known = {f.name for f in dataclasses.fields(ModelOverrides)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"model option(s) {', '.join(unknown)} have no 'hgloc train' flag")
    argv = _flags(TrainConfig, values) + _flags(ModelOverrides, options)
    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    add_options(parser, TrainConfig)
    add_options(parser, ModelOverrides)
    args = parser.parse_args(argv)
    back = from_args(TrainConfig, args, model_options=from_args(ModelOverrides, args).as_options())
    mine, theirs = _comparable(config), _comparable(back)
    differ = sorted(k for k in mine if mine[k] != theirs.get(k))
    if differ:
        raise ValueError(f"setting(s) {', '.join(differ)} cannot be given on the command line")
    return argv


def resume_command(config, world: int = 1) -> str:
    """Return the shell command that continues ``config``'s run from its ``last.pt``.

    A configuration the command line cannot express gets a sentence instead: call
    ``train()`` with ``resume=True``.

    Args:
        config: the run's :class:`~hgloc.training.config.TrainConfig`.
        world: the number of processes; above 1 the command is a ``torchrun`` launch.
    """
    cfg = dataclasses.replace(config, resume=True, overwrite=False)
    try:
        argv = train_argv(cfg)
    except ValueError:  # settings only the Python API knows: say what to do instead
        return f"train() with the same TrainConfig and resume=True (out={config.out})"
    if world > 1:
        local = int(os.environ.get("LOCAL_WORLD_SIZE", world))
        launch = (
            f"torchrun --nproc-per-node {world}"
            if local == world
            else f"torchrun <the same --nnodes/--rdzv-* flags> --nproc-per-node {local}"
        )
        return f"{launch} -m hgloc train {shlex.join(argv)}"
    return shlex.join(["hgloc", "train", *argv])
