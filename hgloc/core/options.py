"""Command-line options derived from config dataclasses: one place for each setting.

A config dataclass declares every setting once, with its type, default, help text and
choices, through :func:`option`::

    @dataclass(frozen=True)
    class EvalConfig:
        data: str = option(help="folder written by 'hgloc prepare'")      # required
        batch_size: int = option(64, help="evaluation batch size")
        device: str = option("auto", choices=DEVICES, help="evaluation device")

:func:`add_options` turns the fields into ``argparse`` options (``batch_size`` becomes
``--batch-size``; a ``bool`` defaulting to False a ``store_true`` flag, one defaulting to
True a ``--no-<name>`` flag; ``X | None`` parses as ``X``), and :func:`from_args` builds
the dataclass back from the parsed namespace. The CLI (:mod:`hgloc.cli.main`) and the recipes
(:mod:`hgloc.experiments.recipe`) build their parsers this way, so a default or a choice list
changed in the dataclass changes ``--help`` and the parsed value alike.

argparse is the library here because the standard library suffices: the derivation is
~100 lines over :func:`dataclasses.fields`, adds no dependency, and keeps today's flag
names and help layout exactly (see docs/architecture.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "Check",
    "HelpFormatter",
    "add_options",
    "at_least",
    "check_fields",
    "check_positive",
    "from_args",
    "in_range",
    "names",
    "option",
    "parse_ints",
    "parse_size",
    "path_kind",
    "positive",
]

_MISSING = dataclasses.MISSING


def option(
    default: Any = _MISSING,
    *,
    help: str,
    choices: Sequence | None = None,
    parse: Callable[[str], Any] | None = None,
    flag: str | None = None,
    positional: bool = False,
    nargs: str | None = None,
    metavar: str | None = None,
    cli: bool = True,
    default_factory: Callable[[], Any] | None = None,
    switches: dict[str, tuple[Any, str]] | None = None,
    check: Check | None = None,
) -> Any:
    """Return a dataclass field carrying its command-line description and its check.

    Args:
        default: the default; omitted for a required setting.
        help: the ``--help`` text (argparse adds the default).
        choices: allowed values (a tuple owned by the module that uses them).
        parse: converts the command-line string (default: from the field's type).
        flag: the option name when not ``--<field-name>`` (e.g. ``"--no-progress"``).
        positional: a positional argument instead of an option.
        nargs: as in argparse (``"+"`` for a list).
        metavar: as in argparse.
        cli: False for settings that only the Python API sets.
        default_factory: as in :func:`dataclasses.field`, for mutable defaults.
        switches: further flags that each set the field to one value, ``{flag: (value,
            help)}`` (``--no-progress`` is ``--progress off``).
        check: the value's check (:func:`positive`, :func:`at_least`, :func:`in_range`,
            :func:`path_kind`), run by :func:`check_fields` with ``choices``; ``None`` (a
            field's "unset") always passes.
    """
    meta = {
        "help": help,
        "choices": choices,
        "parse": parse,
        "flag": flag,
        "positional": positional,
        "nargs": nargs,
        "metavar": metavar,
        "cli": cli,
        "switches": switches or {},
        "check": check,
    }
    if default_factory is not None:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def parse_ints(text: str) -> tuple[int, ...]:
    """Parse ``"1,2,4"`` into ``(1, 2, 4)``.

    Args:
        text: comma-separated integers; empty items are skipped.

    Raises:
        argparse.ArgumentTypeError: an item is not an integer.
    """
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None


def parse_size(text: str) -> tuple[int, int]:
    """Parse ``"224"`` or ``"224x320"`` into ``(H, W)``.

    Args:
        text: one size in pixels (a square) or ``HxW`` (height first); a comma also separates.

    Raises:
        argparse.ArgumentTypeError: not one or two positive integers.
    """
    vals = parse_ints(text.replace("x", ","))
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2 or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"expected a size N or HxW, got {text!r}")
    return vals


def names(text: str) -> list[str]:
    """Parse ``"a, b"`` into ``["a", "b"]``.

    Args:
        text: comma-separated names; whitespace around each is stripped, empty ones dropped.
    """
    return [v.strip() for v in text.split(",") if v.strip()]


class Check:
    """A setting's check: ``test(value)`` true, else ``"<name> must be <what>, got <value>"``."""

    def __init__(self, test: Callable[[Any], bool], what: str) -> None:
        """Build the check.

        Args:
            test: returns True for a valid value (never called with ``None``).
            what: the rule in words, completing "``--epochs`` must be ...".
        """
        self.test, self.what = test, what

    def __call__(self, name: str, value: Any) -> Any:
        """Return ``value`` if valid (``None``, an unset setting, always is).

        Args:
            name: the setting as the message names it (``--epochs`` or ``batch_size``).
            value: the setting's value.

        Raises:
            ValueError: naming ``name``, the rule and the value.
        """
        if value is not None and not self.test(value):
            raise ValueError(f"{name} must be {self.what}, got {value!r}")
        return value


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def at_least(low: float, what: str | None = None, *, integer: bool = True) -> Check:
    """An integer (``integer=False``: any number) ``>= low``; a bool is neither, NaN fails.

    Args:
        low: the smallest valid value.
        what: the rule in words for the message; None says "at least <low>".
        integer: accept only integers; False accepts any number (int or float).
    """
    kind = _is_int if integer else _is_number
    return Check(lambda v: kind(v) and v >= low, what or f"at least {low}")


def positive(what: str = "a positive number") -> Check:
    """A finite number ``> 0``.

    Args:
        what: the rule in words for the message.
    """
    return Check(lambda v: _is_number(v) and 0 < v < float("inf"), what)


def in_range(low: float, high: float, what: str | None = None) -> Check:
    """A number in ``[low, high]`` (NaN is not).

    Args:
        low: the smallest valid value (included).
        high: the largest valid value (included).
        what: the rule in words for the message; None says "in [<low>, <high>]".
    """
    return Check(lambda v: _is_number(v) and low <= v <= high, what or f"in [{low}, {high}]")


def path_kind(kind: str) -> Check:
    """An existing path of ``kind``: ``"file"``, ``"dir"``, or ``"parent"`` (its folder exists).

    Args:
        kind: ``"file"`` (an existing file), ``"dir"`` (an existing folder) or ``"parent"``
            (a path, existing or not, whose folder exists: an output file).

    Raises:
        ValueError: an unknown ``kind``.
    """
    tests = {"file": Path.is_file, "dir": Path.is_dir, "parent": lambda p: p.parent.is_dir()}
    if kind not in tests:
        raise ValueError(f"unknown path kind {kind!r}; valid: {', '.join(tests)}")
    words = {
        "file": "an existing file",
        "dir": "an existing folder",
        "parent": "a path in an existing folder",
    }
    return Check(lambda v: tests[kind](Path(v)), words[kind])


_POSITIVE_INT = at_least(1, "a positive integer")


def check_positive(name: str, value) -> None:
    """Check a setting that must be a positive integer (``batch_size``; a bool is not one).

    Args:
        name: the setting, as the message names it.
        value: its value; here ``None`` fails too (it is not "unset").

    Raises:
        ValueError: naming the setting.
    """
    if value is None or not _POSITIVE_INT.test(value):  # here None is not "unset"
        raise ValueError(f"{name} must be {_POSITIVE_INT.what}, got {value!r}")


def _flag(f: dataclasses.Field) -> str:
    if not f.metadata.get("cli", False) or f.metadata.get("positional"):
        return f.name
    return f.metadata.get("flag") or f"--{f.name.replace('_', '-')}"


def check_fields(config, *, by: str = "flag") -> None:
    """Run every field's ``check`` and ``choices`` of dataclass ``config``, in field order.

    Args:
        config: a dataclass instance whose fields were declared with :func:`option`.
        by: how the messages name a setting: ``"flag"``, its command-line flag
            (``--epochs``; the field for settings the CLI does not take), or ``"field"``
            (``batch_size``, as the Python API calls it).

    Raises:
        ValueError: the first failing field, its rule and its value.
    """
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        check, choices = f.metadata.get("check"), f.metadata.get("choices")
        name = _flag(f) if by == "flag" else f.name
        if check is not None:
            check(name, value)
        if choices is not None and value is not None and value not in choices:
            raise ValueError(f"{name} must be one of {', '.join(map(str, choices))}, got {value!r}")


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with each default printed once.

    argparse's ArgumentDefaultsHelpFormatter appends ``(default: X)`` to every option; this one
    does not when the help text says its default already (``(default: every prepared
    scene)``, ``default: from the training poses``) nor when the default is ``None`` (an
    unset setting, which the help text explains).
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "(default" in text or "default:" in text or action.default is None:
            return text
        return super()._get_help_string(action)


def _base_type(hint) -> Any:
    """Return the type a command-line string converts to for a field annotation."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return _base_type(args[0]) if len(args) == 1 else str
    if origin in (list, tuple):
        args = [a for a in typing.get_args(hint) if a is not Ellipsis]
        return _base_type(args[0]) if args else str
    return hint if hint in (int, float, str, Path) else str


def _cli_fields(cls, exclude: Iterable[str]) -> list[dataclasses.Field]:
    skip = set(exclude)
    return [
        f for f in dataclasses.fields(cls) if f.metadata.get("cli", False) and f.name not in skip
    ]


def add_options(
    parser: argparse.ArgumentParser,
    cls,
    *,
    exclude: Iterable[str] = (),
    defaults: dict | None = None,
) -> argparse.ArgumentParser:
    """Add an option to ``parser`` for every command-line field of dataclass ``cls``.

    Args:
        parser: the parser (or argument group's parser) to add the options to.
        cls: the config dataclass, its fields declared with :func:`option`; fields with
            ``cli=False`` get no option.
        exclude: names of fields to leave out (a command that sets them itself).
        defaults: ``{field: value}`` replacing dataclass defaults for this parser only (e.g.
            a recipe whose precision defaults to ``tf32``).

    Returns:
        ``parser``.
    """
    hints = typing.get_type_hints(cls)
    defaults = defaults or {}
    for f in _cli_fields(cls, exclude):
        meta = f.metadata
        if f.name in defaults:
            default = defaults[f.name]
        elif f.default is not _MISSING:
            default = f.default
        elif f.default_factory is not _MISSING:
            default = f.default_factory()
        else:
            default = _MISSING
        kwargs: dict[str, Any] = {"help": meta["help"]}
        hint = hints[f.name]
        if hint is bool:
            flag = meta["flag"] or (
                f"--no-{f.name.replace('_', '-')}"
                if default is True
                else f"--{f.name.replace('_', '-')}"
            )
            action = "store_false" if default is True else "store_true"
            if action == "store_false":
                # "--no-x (default: True)" would read as the opposite of what it means; the
                # zero-width %(default) stops ArgumentDefaultsHelpFormatter from adding it.
                kwargs["help"] = f"{kwargs['help']} (default: off)%(default).0s"
            parser.add_argument(flag, dest=f.name, action=action, **kwargs)
            continue
        kwargs["type"] = meta["parse"] or _base_type(hint)
        for key in ("choices", "nargs", "metavar"):
            if meta[key] is not None:
                kwargs[key] = list(meta[key]) if key == "choices" else meta[key]
        if meta["positional"]:
            if default is not _MISSING:
                kwargs.update(default=default, nargs=kwargs.get("nargs", "?"))
            parser.add_argument(f.name, **kwargs)
            continue
        flag = meta["flag"] or f"--{f.name.replace('_', '-')}"
        if default is _MISSING:
            kwargs["required"] = True
        else:
            kwargs["default"] = default
        parser.add_argument(flag, dest=f.name, **kwargs)
        _add_switches(parser, f.name, meta.get("switches", {}))
    return parser


def _add_switches(parser, dest: str, switches: dict[str, tuple[Any, str]]) -> None:
    """Add each switch of a field: a flag without a value storing its constant in ``dest``.

    A switch's own default is False ("not given", as for any ``store_true`` flag); the
    parsed default is the field's, because argparse takes the first default of a ``dest``
    and the field's option comes first. The zero-width ``%(default)`` keeps
    ArgumentDefaultsHelpFormatter from printing that False.
    """
    for switch, (value, help) in switches.items():
        parser.add_argument(
            switch,
            dest=dest,
            action="store_const",
            const=value,
            default=False,
            help=f"{help}%(default).0s",
        )


def from_args(cls, args: argparse.Namespace, **overrides):
    """Return ``cls`` built from the parsed ``args`` (fields absent from it keep their defaults).

    Args:
        cls: the config dataclass the options were added for (:func:`add_options`).
        args: the parsed namespace; its attributes that name fields of ``cls`` are taken.
        **overrides: field values that replace the parsed ones.
    """
    parsed = vars(args)
    kwargs = {f.name: parsed[f.name] for f in dataclasses.fields(cls) if f.name in parsed}
    kwargs.update(overrides)
    return cls(**kwargs)
