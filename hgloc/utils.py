"""Small shared pieces: atomic file writes and device resolution."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import torch

from hgloc.errors import HglocError

__all__ = ["atomic_write", "device_type"]


def atomic_write(path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` on a temporary sibling of ``path``, then rename it to ``path``.

    The temporary name is ``.<name>.tmp-<pid><suffix>`` (the suffix kept for writers that
    infer a format from it); it is removed if ``write`` fails, so ``path`` is either the
    complete new file or untouched. Returns ``path``.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def device_type(name: str) -> str:
    """Return ``"cuda"`` or ``"cpu"`` for a ``--device`` value (``auto``, ``cpu``, ``cuda``).

    Raises:
        HglocError: an unknown name, or ``cuda`` where CUDA is not available.
    """
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise HglocError("--device cuda was asked for, but CUDA is not available here")
    if name not in ("cpu", "cuda"):
        raise HglocError(f"unknown device {name!r}: expected auto, cpu or cuda")
    return name
