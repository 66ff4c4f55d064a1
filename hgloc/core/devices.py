"""The ``--device`` values and their resolution: ``auto`` is CUDA where it is available."""

from __future__ import annotations

import torch

from hgloc.core.errors import HglocError

__all__ = ["DEVICES", "resolve_device"]

#: ``--device`` values.
DEVICES = ("auto", "cpu", "cuda")


def resolve_device(name: str) -> str:
    """Return ``"cuda"`` or ``"cpu"`` for a ``--device`` value (``auto``, ``cpu``, ``cuda``).

    Args:
        name: the ``--device`` value, one of :data:`DEVICES`; ``auto`` picks CUDA where it is
            available, else the CPU.

    Raises:
        HglocError: an unknown name, or ``cuda`` where CUDA is not available.
    """
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise HglocError("--device cuda was asked for, but CUDA is not available here")
    if name not in DEVICES:
        raise HglocError(f"unknown device {name!r}: expected {', '.join(DEVICES)}")
    return name
