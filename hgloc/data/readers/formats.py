"""``prepare --format``: which dataset a folder holds, and opening its scenes.

The formats are the descriptors of :mod:`hgloc.data.readers.registry`; importing this
module imports every built-in reader, which registers its format (import the registry's
functions from here, and every built-in format is registered):

- ``7scenes``: :mod:`hgloc.data.readers.sevenscenes` (``TrainSplit.txt``/``TestSplit.txt``);
- ``cambridge``: :mod:`hgloc.data.readers.cambridge` (``dataset_train.txt``/``dataset_test.txt``);
- ``colmap``: :mod:`hgloc.data.readers.colmap` (``sparse/0`` with ``cameras``/``images`` files);
- ``poses``: :mod:`hgloc.data.readers.poselist` (``poses.txt`` and ``images/``, or ``--poses``);
- ``12scenes``: :mod:`hgloc.data.readers.twelvescenes` (``<apt>/<room>/split.txt``, ``<apt>.zip``).
"""

from __future__ import annotations

import contextlib
import os
import zipfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from hgloc.core.errors import DataError
from hgloc.core.lazy import load_plugins

# Imported for their registrations (each module ends with register_format).
from hgloc.data.readers import cambridge, colmap, poselist, sevenscenes, twelvescenes  # noqa: F401
from hgloc.data.readers.access import check_scene_name, clean_member, zip_prefix
from hgloc.data.readers.registry import FormatDescriptor, Selection, registered

__all__ = [
    "DEFAULT_FORMAT",
    "FORMATS",
    "FormatNames",
    "check_options",
    "detect_format",
    "find_format",
    "format_names",
    "format_table",
    "formats",
    "get_format",
    "open_sources",
]

#: The format of a manifest that names none (prepared before ``dataset`` was recorded), and
#: ``hgloc synth``'s default layout.
DEFAULT_FORMAT = "7scenes"


def formats(strict: bool = True) -> list[FormatDescriptor]:
    """Return every registered format, in listing order.

    The built-in ones come first, then those of the ``HGLOC_PLUGINS`` modules and any
    registered since (:func:`hgloc.data.readers.registry.registered`).

    Args:
        strict: raise for an ``HGLOC_PLUGINS`` module that cannot be imported (False: leave
            its formats out; for help texts built before a command's error handling).

    Raises:
        ValueError: with ``strict``, naming the module that cannot be imported.
    """
    load_plugins(strict)
    return registered()


def format_names() -> tuple[str, ...]:
    """Return the registered format names, in listing order (the ``--format`` choices)."""
    return tuple(desc.name for desc in formats())


def get_format(name: str) -> FormatDescriptor:
    """Return the descriptor of format ``name``.

    Args:
        name: a ``--format`` value (``7scenes``, ``cambridge``, ...).

    Raises:
        ValueError: an unknown name; the message lists the registered ones.
    """
    desc = find_format(name)
    if desc is None:
        raise ValueError(f"unknown format {name!r}: expected one of {', '.join(format_names())}")
    return desc


def find_format(name: str | None) -> FormatDescriptor | None:
    """Return the descriptor of ``name``, or None (a manifest naming an unregistered format).

    Args:
        name: a format name (a manifest's ``dataset``); None finds nothing.
    """
    return next((desc for desc in formats() if desc.name == name), None)


class FormatNames(Sequence):
    """The registered format names as a live sequence (a format registered later is in it).

    Used where a tuple of names is taken once, at import (``option(choices=...)``); its
    ``repr`` and equality are those of the tuple.
    """

    @staticmethod
    def _names() -> tuple[str, ...]:
        return tuple(desc.name for desc in formats(strict=False))

    def __getitem__(self, index):
        """Return the name (or, for a slice, the tuple of names) at ``index``."""
        return self._names()[index]

    def __len__(self) -> int:
        """Return how many formats are registered now."""
        return len(self._names())

    def __iter__(self) -> Iterator[str]:
        """Iterate over the names registered now, in listing order."""
        return iter(self._names())

    def __contains__(self, name) -> bool:
        """Return whether ``name`` is a registered format now."""
        return name in self._names()

    def __eq__(self, other) -> bool:
        """Compare as the tuple of names (equal to a sequence of the same names, in order)."""
        return self._names() == (tuple(other) if isinstance(other, Sequence) else other)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        """Return the ``repr`` of the tuple of names."""
        return repr(self._names())


#: ``--format`` values: every registered format (a live view of the registry).
FORMATS = FormatNames()


def _marked() -> list:
    return [f for f in formats() if f.markers]


def _zip_kind(path: Path) -> str | None:
    """Return the format whose markers an archive holds (see :func:`zip_prefix`).

    ``""`` when it holds none, None when it cannot be read.
    """
    try:
        with zipfile.ZipFile(path) as z:
            names = [clean_member(n) for n in z.namelist()]
    except (OSError, zipfile.BadZipFile, ValueError):
        return None
    for fmt in _marked():
        if zip_prefix(names, path.stem, fmt.markers) is not None:
            return fmt.name
    return ""


def _is_dir_of(path: Path, markers) -> bool:
    return any((path / m).is_file() for m in markers)


def _scan(root: Path) -> tuple[dict[str, list[str]], list[str]]:
    """Return ``({format: [what was found]}, [unreadable archives])`` of a folder."""
    found: dict[str, list[str]] = {}
    broken: list[str] = []
    marked = _marked()
    for fmt in marked:
        if _is_dir_of(root, fmt.markers):
            found.setdefault(fmt.name, []).append(root.name)
    if not found:
        for entry in sorted(root.iterdir()):
            if entry.is_dir():
                for fmt in marked:
                    if _is_dir_of(entry, fmt.markers):
                        found.setdefault(fmt.name, []).append(entry.name)
            elif entry.is_file() and entry.suffix.lower() == ".zip":
                kind = _zip_kind(entry)
                if kind is None:
                    broken.append(entry.name)
                elif kind:
                    found.setdefault(kind, []).append(entry.stem)
    for fmt in formats():
        what = fmt.detect(root) if fmt.detect is not None else []
        if what:
            found[fmt.name] = list(what)
    return found, broken


def detect_format(root: str | os.PathLike | None, poses: str | os.PathLike | None = None) -> str:
    """Return the format of ``root`` (``prepare`` without ``--format``).

    ``--poses FILE`` means the first format taking ``--poses`` (``poses``). Otherwise the
    folder (or its entries) is matched against every format; exactly one must match.

    Args:
        root: ``--root``, the folder to look in; None only with ``poses``.
        poses: ``--poses``, a pose list file; when given, ``root`` is not looked at.

    Raises:
        DataError: no folder, nothing recognised (unreadable archives are named), or more than
            one format (the message names the candidates and the ``--format`` to pass).
    """
    if poses is not None:
        return next(f.name for f in formats() if "poses" in f.options)
    if root is None:
        raise DataError(
            "no input: pass --root FOLDER (7-Scenes, Cambridge Landmarks, a COLMAP project), "
            "or --poses FILE --images DIR for a pose list"
        )
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"--root {root} is not a folder")
    found, broken = _scan(root)
    kinds = [f for f in format_names() if f in found]
    if len(kinds) == 1:
        return kinds[0]
    if kinds:
        what = "; ".join(f"{get_format(f).what}: {', '.join(found[f])}" for f in kinds)
        raise DataError(
            f"{root} holds more than one kind of dataset ({what}); pass "
            f"--format {'|'.join(kinds)} to say which to prepare"
        )
    expected = "; ".join(f.what for f in formats())
    extra = f"; unreadable archives: {', '.join(broken)}" if broken else ""
    raise DataError(f"no dataset recognised in {root}: expected {expected}{extra}")


def check_options(fmt: str, **given) -> None:
    """Reject options ``fmt`` does not take (``depth=True``, ``scale=2.0``...) before any work.

    Args:
        fmt: a ``--format`` value.
        **given: ``prepare``'s input options by name (:data:`~hgloc.data.readers.registry.OPTIONS`);
            a value of None or False counts as not given.

    Raises:
        ValueError: ``--FLAG does not apply to --format FMT: why``; an unknown format.
    """
    takes = get_format(fmt).options
    for key, value in given.items():
        if value not in (None, False) and key not in takes:
            flag = "--" + key.replace("_", "-")
            raise ValueError(f"{flag} does not apply to --format {fmt}: {_why(key, takes)}")


def _why(key: str, takes) -> str:
    if key == "depth":
        return f"only {' and '.join(f.title for f in formats() if f.has_depth)} have depth maps"
    why = {
        "test_list": "its split comes from the dataset's own files",
        "test_glob": "its split comes from the dataset's own files",
        "scale": "its poses are in metres",
    }
    return why.get(key, f"it applies to {'/'.join(sorted(takes)) or 'other formats'}")


def open_sources(fmt: str, sel: Selection, stack: contextlib.ExitStack) -> list:
    """Return the opened :class:`~hgloc.data.readers.base.SceneSource` of every selected scene.

    Each is entered into ``stack`` (closed with it); the format's descriptor opens them.

    Args:
        fmt: a ``--format`` value.
        sel: the input options that pick the scenes (``--root``, ``--scenes``, ...).
        stack: where each opened source is entered.

    Raises:
        DataError: no scene, an unknown scene name, or unreadable input.
        HglocError: ``colmap`` without pycolmap.
        ValueError: an unknown format, or several scenes for a single-scene format.
    """
    desc = get_format(fmt)
    for scene in sel.scenes or ():  # each names the output folder --out/<scene>
        check_scene_name(scene, "--scenes")
    return desc.open(desc, sel, stack)


def format_table() -> str:
    """Return the registered formats as a markdown table (docs/data-format.md holds it).

    One row per format: its name, the ``prepare`` options it takes, whether it has depth, its
    own test split and its cameras, the pose sets ``hgloc score --truth`` reads from a raw
    folder of it, and ``hgloc synth --zipped``'s container.
    """
    rows = [
        "| `--format` | dataset | prepare options | depth | own test split | cameras "
        "| `score --truth` raw | `synth --zipped` |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    yes = {True: "yes", False: "no"}
    for f in formats():
        options = ", ".join(f"`--{o.replace('_', '-')}`" for o in sorted(f.options)) or "-"
        truth = ", ".join(f"`{t}`" for t in f.truth) or "-"
        rows.append(
            f"| `{f.name}` | {f.title} | {options} | {yes[f.has_depth]} | {yes[f.test_split]} "
            f"| {yes[f.intrinsics]} | {truth} | {f'`{f.synth_zip}`' if f.synth_zip else '-'} |"
        )
    return "\n".join(rows) + "\n"
