"""The PNG files hgloc writes, saved atomically, marked and recorded as hgloc's.

Each is saved atomically with a ``Software: hgloc ...`` text chunk and recorded in its
folder's record of hgloc's outputs (:mod:`hgloc.core.ownership`), so that a rerun replaces its
own plots and never a user's picture: the ``Software`` chunk is no proof (any matplotlib
figure carries one), the record is; :func:`is_our_png` only tells the mark.
"""

from __future__ import annotations

import struct
from pathlib import Path

from hgloc import __version__
from hgloc.core.ownership import write_recorded

__all__ = ["is_our_png", "save_png"]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_DPI = 110


def _png_text(path, limit: int = 1 << 16) -> dict[str, str] | None:
    """Return the ``tEXt`` chunks before the image data of PNG ``path``, or None if not a PNG."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(limit)
    except OSError:
        return None
    if not data.startswith(_PNG_SIGNATURE):
        return None
    out, pos = {}, 8
    while pos + 8 <= len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        if kind in (b"IDAT", b"IEND"):
            break
        if kind == b"tEXt" and b"\0" in body:
            key, value = body.split(b"\0", 1)
            out[key.decode("latin-1")] = value.decode("latin-1")
        pos += 12 + length
    return out


def is_our_png(path) -> bool:
    """Whether ``path`` is a PNG written by hgloc's plots (``Software`` names hgloc or matplotlib).

    matplotlib is accepted too: plots written before hgloc named itself there carry
    matplotlib's own ``Software`` chunk.

    Args:
        path: the file to look at (a missing, unreadable or non-PNG one is not).
    """
    text = _png_text(path)
    if text is None:
        return False
    software = text.get("Software", "").lower()
    return software.startswith("hgloc") or software.startswith("matplotlib")


def save_png(fig, path) -> Path:
    """Save a matplotlib figure as a PNG atomically (``Software: hgloc ...``), record it, close it.

    Args:
        fig: the figure (closed afterwards, written or not).
        path: the PNG file to write; returned.

    Raises:
        HglocError: ``path`` exists and hgloc's record does not list it unchanged
            (:func:`hgloc.core.ownership.is_recorded`: a user's picture, or a plot of an hgloc
            without the record).
    """
    import matplotlib
    import matplotlib.pyplot as plt

    meta = {"Software": f"hgloc {__version__} (matplotlib {matplotlib.__version__})"}
    try:
        return write_recorded(
            path,
            lambda p: fig.savefig(p, dpi=_DPI, format="png", metadata=meta, bbox_inches="tight"),
            what="a plot written by hgloc",
        )
    finally:
        plt.close(fig)
