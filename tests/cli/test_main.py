"""The hgloc command line: help, exit codes, and every flag of hgloc 0.1 with its default."""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys

import pytest

from hgloc.cli.main import COMMANDS, _parser, main


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_help(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert "usage: hgloc " + command in capsys.readouterr().out


def test_usage_error_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["prepare", "--root", "x"])
    assert exc.value.code == 2


def test_models_lists_presets(capsys):
    assert main(["models"]) == 0
    out = capsys.readouterr().out
    for name in ("resnet34-pose", "hourglass-pose", "hourglasssum-pose"):
        assert name in out
    assert "229,598,439" in out  # hourglasssum-pose at 224: the ~205M-parameter FC head


def test_python_m_hgloc():
    proc = subprocess.run(
        [sys.executable, "-m", "hgloc", "--version"], capture_output=True, text=True
    )
    assert proc.returncode == 0 and proc.stdout.startswith("hgloc ")


#: The flags and defaults of 0.1 (snapshot taken from its parser before the derivation).
#: A ``store_true`` flag is listed with False; ``--no-progress`` keeps its name (its
#: destination is now ``progress``, default True).
FLAGS_0_1 = {
    "prepare": {
        "--root": None,
        "--out": None,
        "--scenes": None,
        "--workers": None,
        "--frames-per-shard": 1000,
        "--compression": "none",
        "--on-error": "fail",
        "--depth": False,
        "--image-size": 256,
        "--no-progress": False,
    },
    "train": {
        "--data": None,
        "--scene": None,
        "--model": "hourglasssum-pose",
        "--out": None,
        "--epochs": 120,
        "--milestones": None,
        "--batch-size": 40,
        "--lr": 0.001,
        "--weight-decay": 1e-05,
        "--beta": None,
        "--loss": "beta",
        "--encoder-weights": "imagenet",
        "--crop-size": (224, 224),
        "--jitter": None,
        "--fusion": None,
        "--head": None,
        "--spp-levels": None,
        "--hidden": None,
        "--dropout": None,
        "--val": "none",
        "--monitor-test": False,
        "--resume": False,
        "--overwrite": False,
        "--device": "auto",
        "--precision": "auto",
        "--workers": 4,
        "--in-memory": False,
        "--eval-every": 10,
        "--seed": 0,
        "--no-progress": False,
    },
    "eval": {
        "--checkpoint": None,
        "--data": None,
        "--scene": None,
        "--out": None,
        "--table": None,
        "--baseline": False,
        "--batch-size": 64,
        "--device": "auto",
        "--workers": 0,
    },
    "localize": {
        "--checkpoint": None,
        "--device": "auto",
        "--batch-size": 16,
        "--format": "jsonl",
        "--output": None,
    },
    "synth": {
        "--scene": "synthroom",
        "--train-seqs": (1, 2),
        "--test-seqs": (3,),
        "--frames": 100,
        "--seed": 0,
        "--zipped": False,
        "--overwrite": False,
        "--trajectory": None,
        "--test-trajectory": None,
        "--every": 1,
        "--trajectory-convention": "auto",
    },
    "demo": {"--out": "cache/demo", "--device": "cpu"},
    "models": {},
}


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    p = _parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _norm(v):
    if isinstance(v, (list, tuple)):
        return tuple(v)
    return str(v) if hasattr(v, "__fspath__") else v


@pytest.mark.parametrize("command", sorted(FLAGS_0_1))
def test_every_old_flag_keeps_its_default(command):
    parser = _subparsers()[command]
    actions = {s: a for a in parser._actions for s in a.option_strings}
    for flag, default in FLAGS_0_1[command].items():
        assert flag in actions, f"hgloc {command} {flag} is gone"
        action = actions[flag]
        if flag.startswith("--no-"):
            assert isinstance(action, argparse._StoreFalseAction) or action.default is False
            continue
        assert _norm(action.default) == _norm(default), (command, flag, action.default)
        assert action.help and "%" not in action.help.replace("%%", ""), (command, flag)


def test_train_defaults_come_from_the_dataclass():
    from hgloc.core.options import from_args
    from hgloc.training.config import TrainConfig

    args = _parser().parse_args(["train", "--data", "d", "--scene", "s", "--out", "o"])
    config = from_args(TrainConfig, args)
    for f in dataclasses.fields(TrainConfig):
        if f.metadata.get("cli") and f.name not in ("data", "scene", "out"):
            assert getattr(config, f.name) == f.default, f.name


def test_help_documents_every_flag_with_its_default(capsys):
    for command, parser in _subparsers().items():
        text = parser.format_help()
        for flag in FLAGS_0_1.get(command, {}):
            assert flag in text, (command, flag)
        assert "(default:" in text or command == "models", command


def test_models_lists_the_encoders_with_sizes(capsys):
    assert main(["models"]) == 0
    out = capsys.readouterr().out.split("encoders")[1]
    for name, parameters in (
        ("resnet18", "11,176,512"),
        ("resnet34", "21,284,672"),
        ("resnet50", "23,508,032"),
    ):
        line = next(x for x in out.splitlines() if x.startswith(name + " "))
        assert parameters in line, line
    assert "timm:NAME" in out


def _all_parsers() -> list[tuple[str, argparse.ArgumentParser]]:
    from hgloc.experiments.recipe import recipe_parser

    return [("hgloc", _parser()), *_subparsers().items(), ("recipe", recipe_parser("a recipe"))]


@pytest.mark.parametrize(
    "name, parser", _all_parsers(), ids=lambda v: v if isinstance(v, str) else ""
)
def test_no_parser_takes_an_abbreviated_flag(name, parser, capsys):
    flags = [s for a in parser._actions for s in a.option_strings if s.startswith("--")]
    flags = [f for f in flags if f != "--help"]
    if not flags:
        pytest.skip(f"{name} has no long flags")
    flag = max(flags, key=len)
    required = [a for a in parser._actions if a.required and a.option_strings]
    argv = [x for a in required if flag not in a.option_strings for x in (a.option_strings[0], "x")]
    positionals = [a for a in parser._actions if not a.option_strings]
    argv += ["models" if isinstance(a, argparse._SubParsersAction) else "x" for a in positionals]
    assert parser.allow_abbrev is False
    with pytest.raises(SystemExit) as exc:
        parser.parse_args([flag[:-1], *argv])
    assert exc.value.code == 2
    assert "unrecognized arguments" in capsys.readouterr().err


def test_encoder_is_not_taken_as_encoder_weights():
    args = _parser().parse_args(
        ["train", "--data", "d", "--scene", "s", "--out", "o", "--encoder", "resnet18"]
    )
    assert args.encoder == "resnet18" and args.encoder_weights == "imagenet"


def test_help_prints_each_default_once():
    from hgloc.core.options import HelpFormatter

    for command, parser in _subparsers().items():
        text = " ".join(parser.format_help().split())
        assert "(default: None)" not in text, command
        formatter = HelpFormatter(f"hgloc {command}")
        for action in parser._actions:
            said = action.help and ("(default" in action.help or "default:" in action.help)
            if said:  # the help says its default: nothing is appended
                assert formatter._get_help_string(action) == action.help, (command, action.dest)


@pytest.mark.parametrize(
    "extra, message",
    [
        (
            ["--encoder", "resnet99"],
            "encoder='resnet99' is not a registered encoder; choose one of",
        ),
        (["--crop-size", "100"], "input_size=[100, 100] must be multiples of 32"),
        (["--model", "nope-pose"], "unknown model preset 'nope-pose'; valid presets:"),
    ],
)
def test_model_settings_are_usage_errors_before_any_file(extra, message, tmp_path, capsys):
    out = tmp_path / "run"
    argv = [
        "train",
        "--data",
        str(tmp_path),
        "--scene",
        "s",
        "--out",
        str(out),
        "--encoder-weights",
        "none",
        *extra,
    ]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_every_argument_parser_in_the_repository_refuses_abbreviations():
    import ast

    from tests.helpers import REPO

    found, lax = 0, []
    for folder in ("hgloc", "benchmarks", "recipes"):
        for path in sorted((REPO / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                func = getattr(node, "func", None)
                if isinstance(node, ast.Call) and getattr(func, "attr", None) == "ArgumentParser":
                    found += 1
                    off = any(
                        k.arg == "allow_abbrev" and getattr(k.value, "value", None) is False
                        for k in node.keywords
                    )
                    if not off:
                        lax.append(f"{path.relative_to(REPO)}:{node.lineno}")
    assert found >= 3 and not lax, lax
