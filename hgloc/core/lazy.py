"""Names of a package resolved on first use, so that importing it stays light."""

from __future__ import annotations

import importlib
from collections.abc import Callable


def lazy_exports(
    package: str, exports: dict[str, str]
) -> tuple[Callable[[str], object], list[str]]:
    """Return ``(__getattr__, __all__)`` for ``package``: ``exports`` maps name -> module.

    A package assigns both at module level; ``from package import name`` then imports the
    module that defines ``name`` only when it is asked for (PEP 562).
    """

    def __getattr__(name: str):
        if name in exports:
            return getattr(importlib.import_module(exports[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    return __getattr__, sorted(exports)
