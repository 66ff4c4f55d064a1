"""Late imports: names of a package resolved on first use, and the ``HGLOC_PLUGINS`` modules."""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable


def lazy_exports(
    package: str, exports: dict[str, str]
) -> tuple[Callable[[str], object], list[str]]:
    """Return ``(__getattr__, __all__)`` for ``package``: ``exports`` maps name -> module.

    A package assigns both at module level; ``from package import name`` then imports the
    module that defines ``name`` only when it is asked for (PEP 562).

    Args:
        package: the package's dotted name (``__name__``), for the ``AttributeError`` message.
        exports: each public name mapped to the dotted name of the module that defines it.
    """

    def __getattr__(name: str):
        if name in exports:
            return getattr(importlib.import_module(exports[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__, sorted(exports)


#: ``HGLOC_PLUGINS`` modules imported so far, and why those that failed could not be.
_LOADED: set[str] = set()
_ERRORS: dict[str, str] = {}


def load_plugins(strict: bool = True) -> None:
    """Import the modules named in ``HGLOC_PLUGINS`` (comma-separated), once each.

    Plug-in encoders (:mod:`hgloc.models.encoders`) and dataset formats
    (:mod:`hgloc.data.readers.formats`) register themselves there; both registries call this
    before they are read, so child processes (``hgloc`` subprocesses, torchrun ranks) know
    them too.

    Args:
        strict: raise for a module that cannot be imported (every lookup does; the error is
            kept and raised again by each strict call); False records it only (a parser's
            ``--format`` choices, built before the command's own error handling).

    Raises:
        ValueError: with ``strict``, naming the module that cannot be imported and why.
    """
    for module in os.environ.get("HGLOC_PLUGINS", "").split(","):
        module = module.strip()
        if module and module not in _LOADED:
            _LOADED.add(module)
            try:
                importlib.import_module(module)
            except ImportError as err:
                _ERRORS[module] = f"HGLOC_PLUGINS names {module!r}, which cannot be imported: {err}"
        if strict and module in _ERRORS:
            raise ValueError(_ERRORS[module])
