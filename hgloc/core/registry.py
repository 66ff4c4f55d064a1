"""One rule for the name-keyed registries of plug-ins that hgloc's commands list as choices.

``--launcher`` (:data:`hgloc.experiments.launch.LAUNCHERS`) and ``--features``
(:data:`hgloc.refine.features.FEATURES`) each map a name to a callable; :func:`register`
checks the name and the callable once for both.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

__all__ = ["register"]

T = TypeVar("T", bound=Callable)


def register(registry: dict, kind: str, name: str, entry: T, *, replace: bool = False) -> T:
    """Put ``entry`` into ``registry`` as ``name``; return it.

    Args:
        registry: the registry (a live mapping: its keys are a command's choices).
        kind: what the registry holds, for the messages (``"launcher"``, ``"features"``).
        name: the choice's name: lowercase letters, digits, ``-`` and ``_`` (it is also a
            flag value and may be part of a file name).
        entry: the callable registered.
        replace: allow replacing an entry of that name.

    Raises:
        ValueError: a bad name, a name taken (without ``replace``), or an entry that is not
            callable.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"{kind} name {name!r}: lowercase letters, digits, '-' or '_'")
    if not all(c.islower() or c.isdigit() or c in "-_" for c in name):
        raise ValueError(f"{kind} name {name!r}: lowercase letters, digits, '-' or '_'")
    if name in registry and not replace:
        raise ValueError(f"{kind} {name!r} is registered already (replace=True to replace it)")
    if not callable(entry):
        raise ValueError(f"{kind} {name!r}: {entry!r} is not callable")
    registry[name] = entry
    return entry
