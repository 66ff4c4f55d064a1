"""Command-line options derived from config dataclasses (:mod:`hgloc.core.options`)."""

from __future__ import annotations

import argparse
import dataclasses
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

from hgloc.core.options import (
    Check,
    HelpFormatter,
    add_options,
    at_least,
    check_fields,
    check_positive,
    from_args,
    in_range,
    names,
    option,
    parse_ints,
    parse_size,
    path_kind,
    positive,
)


@dataclass(frozen=True)
class Cfg:
    data: str = option(help="input folder")  # required
    out: Path = option(Path("o"), help="output")
    batch_size: int = option(8, help="batch size")
    lr: float | None = option(None, help="learning rate")
    levels: tuple[int, ...] = option((1, 2), parse=parse_ints, help="levels")
    mode: str = option("a", choices=("a", "b"), help="mode")
    fast: bool = option(False, help="go fast")
    progress: bool = option(True, help="show progress")
    api_only: int = option(3, cli=False, help="not on the command line")
    tags: list = option(default_factory=list, cli=False, help="tags")
    level: str = option("auto", help="level", switches={"--quiet": ("off", "be quiet")})


def parser(**kw) -> argparse.ArgumentParser:
    return add_options(argparse.ArgumentParser(), Cfg, **kw)


def test_option_stores_its_metadata():
    f = {f.name: f for f in dataclasses.fields(Cfg)}
    assert f["mode"].metadata["choices"] == ("a", "b")
    assert f["mode"].metadata["help"] == "mode"
    assert f["api_only"].metadata["cli"] is False
    assert f["tags"].default_factory() == [] and f["tags"].default is dataclasses.MISSING
    assert f["data"].default is dataclasses.MISSING
    assert f["level"].metadata["switches"] == {"--quiet": ("off", "be quiet")}
    assert f["out"].metadata["switches"] == {}


def test_parse_ints():
    assert parse_ints("1,2,4") == (1, 2, 4)
    assert parse_ints(" 3 , 5,") == (3, 5)
    assert parse_ints("") == ()
    with pytest.raises(argparse.ArgumentTypeError, match=r"comma-separated integers, got '1,x'"):
        parse_ints("1,x")


def test_parse_size():
    assert parse_size("224") == (224, 224)
    assert parse_size("224x320") == (224, 320)
    assert parse_size("2,3") == (2, 3)
    for bad in ("0", "1x2x3", "4x0", ""):
        with pytest.raises(argparse.ArgumentTypeError, match="expected a size N or HxW"):
            parse_size(bad)


def test_names():
    assert names("a, b,,c ") == ["a", "b", "c"]
    assert names("") == []


@pytest.mark.parametrize("value", [1, 40])
def test_check_positive_accepts(value):
    check_positive("batch_size", value)


@pytest.mark.parametrize("value", [0, -1, 2.0, True, "3", None])
def test_check_positive_rejects_naming_the_setting(value):
    with pytest.raises(
        ValueError, match=rf"^batch_size must be a positive integer, got {value!r}$"
    ):
        check_positive("batch_size", value)


def test_defaults_and_types():
    args = parser().parse_args(["--data", "d"])
    assert args.data == "d"
    assert args.out == Path("o")
    assert args.batch_size == 8 and args.lr is None
    assert args.levels == (1, 2) and args.mode == "a"
    assert args.fast is False and args.progress is True
    assert args.level == "auto"
    assert not hasattr(args, "api_only") and not hasattr(args, "tags")


def test_values_are_converted_from_the_annotation():
    args = parser().parse_args(
        ["--data", "d", "--out", "x/y", "--batch-size", "3", "--lr", "0.5", "--levels", "4,8"]
    )
    assert args.out == Path("x/y") and isinstance(args.out, Path)
    assert args.batch_size == 3 and args.lr == 0.5
    assert args.levels == (4, 8)


def test_bool_flags():
    p = parser()
    assert p.parse_args(["--data", "d", "--fast"]).fast is True
    assert p.parse_args(["--data", "d", "--no-progress"]).progress is False
    with pytest.raises(SystemExit):
        p.parse_args(["--data", "d", "--progress"])


def test_help_of_a_no_flag_says_off_not_true():
    text = parser().format_help()
    assert "--no-progress" in text
    p = add_options(
        argparse.ArgumentParser(formatter_class=argparse.ArgumentDefaultsHelpFormatter), Cfg
    )
    helptext = " ".join(p.format_help().split())
    assert "show progress (default: off)" in helptext
    assert "(default: True)" not in helptext


def test_required_and_choices(capsys):
    with pytest.raises(SystemExit):
        parser().parse_args([])
    assert "--data" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parser().parse_args(["--data", "d", "--mode", "c"])
    assert "invalid choice: 'c'" in capsys.readouterr().err


def test_switch_sets_the_field():
    p = parser()
    assert p.parse_args(["--data", "d", "--quiet"]).level == "off"
    assert p.parse_args(["--data", "d", "--level", "x"]).level == "x"
    assert p.parse_args(["--data", "d"]).level == "auto"


def test_exclude_and_defaults():
    p = parser(exclude=["mode"], defaults={"batch_size": 99, "data": "given"})
    args = p.parse_args([])
    assert args.batch_size == 99 and args.data == "given"
    assert not hasattr(args, "mode")


def test_positional_and_custom_flag():
    @dataclass(frozen=True)
    class P:
        src: str = option(help="source", positional=True)
        dst: str = option("here", help="destination", positional=True)
        verbose: bool = option(False, flag="-v", help="chatty")
        files: list[str] | None = option(None, nargs="+", help="files")

    p = add_options(argparse.ArgumentParser(), P)
    a = p.parse_args(["s", "-v", "--files", "a", "b"])
    assert (a.src, a.dst, a.verbose, a.files) == ("s", "here", True, ["a", "b"])
    assert p.parse_args(["s", "t"]).dst == "t"


def test_from_args_builds_the_dataclass():
    args = parser().parse_args(["--data", "d", "--mode", "b"])
    cfg = from_args(Cfg, args, batch_size=5)
    assert cfg == Cfg(data="d", mode="b", batch_size=5)
    assert cfg.api_only == 3 and cfg.tags == []


def test_from_args_ignores_unknown_names():
    cfg = from_args(Cfg, argparse.Namespace(data="d", command="train"))
    assert cfg == Cfg(data="d")


@dataclass(frozen=True)
class Checked:
    epochs: int = option(1, check=at_least(1), help="epochs")
    workers: int = option(0, check=at_least(0, "0 (in-process) or more"), help="workers")
    lr: float = option(0.1, check=positive(), help="lr")
    fraction: float | None = option(None, check=in_range(0, 1), help="a fraction")
    mode: str = option("a", choices=("a", "b"), help="mode")
    root: str = option(".", check=path_kind("dir"), help="a folder")
    api_only: int = option(2, cli=False, check=at_least(2), help="not on the command line")


def test_check_fields_accepts_the_defaults_and_unset_values():
    check_fields(Checked())
    check_fields(Checked(fraction=1.0, lr=3, workers=7))


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"epochs": 0}, "--epochs must be at least 1, got 0"),
        ({"epochs": True}, "--epochs must be at least 1, got True"),
        ({"epochs": 2.5}, "--epochs must be at least 1, got 2.5"),
        ({"workers": -1}, "--workers must be 0 (in-process) or more, got -1"),
        ({"lr": 0.0}, "--lr must be a positive number, got 0.0"),
        ({"lr": float("nan")}, "--lr must be a positive number, got nan"),
        ({"lr": float("inf")}, "--lr must be a positive number, got inf"),
        ({"fraction": 1.5}, "--fraction must be in [0, 1], got 1.5"),
        ({"mode": "c"}, "--mode must be one of a, b, got 'c'"),
        ({"root": "/no/such/folder"}, "--root must be an existing folder, got '/no/such/folder'"),
        ({"api_only": 1}, "api_only must be at least 2, got 1"),
    ],
)
def test_check_fields_names_the_flag_the_rule_and_the_value(kw, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        check_fields(Checked(**kw))


def test_path_kinds(tmp_path):
    (tmp_path / "f").write_text("x")
    assert path_kind("file")("--f", str(tmp_path / "f")) == str(tmp_path / "f")
    assert path_kind("parent")("--o", tmp_path / "new") == tmp_path / "new"
    with pytest.raises(ValueError, match="--f must be an existing file"):
        path_kind("file")("--f", tmp_path)
    with pytest.raises(ValueError, match="unknown path kind 'socket'"):
        path_kind("socket")


def test_the_check_travels_with_the_field():
    field = {f.name: f for f in dataclasses.fields(Checked)}["epochs"]
    assert isinstance(field.metadata["check"], Check)


def test_help_formatter_prints_each_default_once():
    @dataclass(frozen=True)
    class Helped:
        scenes: str | None = option(None, help="scenes (default: every prepared scene)")
        jitter: float | None = option(None, help="jitter strength, unset = off")
        size: int = option(256, help="image size")
        beta: float = option(1.0, help="weight; default: from the poses")

    p = add_options(argparse.ArgumentParser(formatter_class=HelpFormatter), Helped)
    text = " ".join(p.format_help().split())
    assert "(default: every prepared scene)" in text and "(default: None)" not in text
    assert "image size (default: 256)" in text
    assert "default: from the poses (default" not in text and text.count("(default") == 2


def test_check_fields_can_name_the_field_as_the_python_api_does():
    with pytest.raises(ValueError, match=r"^epochs must be at least 1, got 0$"):
        check_fields(Checked(epochs=0), by="field")
    with pytest.raises(ValueError, match=r"^mode must be one of a, b, got 'c'$"):
        check_fields(Checked(mode="c"), by="field")


@pytest.mark.parametrize(
    "module, cls, name",
    [
        ("hgloc.training.config", "TrainConfig", "epochs"),
        ("hgloc.training.config", "TrainConfig", "workers"),
        ("hgloc.evaluation.evaluate", "EvalConfig", "batch_size"),
        ("hgloc.evaluation.evaluate", "EvalConfig", "workers"),
        ("hgloc.deploy.localize", "LocalizeConfig", "batch_size"),
    ],
)
def test_the_configs_declare_their_checks_with_the_option(module, cls, name):
    import importlib

    config = getattr(importlib.import_module(module), cls)
    field = {f.name: f for f in dataclasses.fields(config)}[name]
    assert isinstance(field.metadata["check"], Check)


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"loss": "l1"}, "--loss must be one of beta, learned, got 'l1'"),
        ({"novel_views": 1.5}, "--novel-views must be a fraction in [0, 1], got 1.5"),
        ({"view_min_valid": -0.1}, "--view-min-valid must be in [0, 1], got -0.1"),
        ({"resume": True, "overwrite": True}, "--resume and --overwrite exclude each other"),
        ({"val": "10%"}, "--val '10%'"),
        ({"model_options": {"encoder": "resnet99"}}, "encoder='resnet99' is not a registered"),
    ],
)
def test_a_train_config_checks_each_setting_in_check_options(kw, message):
    """TrainConfig.check_options is where a training's settings are checked (not train.py)."""
    from hgloc.training.config import TrainConfig

    config = TrainConfig(data="d", scene="s", out="o", encoder_weights=None, **kw)
    with pytest.raises(ValueError, match=re.escape(message)):
        config.check_options()
