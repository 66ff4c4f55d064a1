"""How a reader knows a scene ``hgloc synth`` wrote: its marker file or archive comment.

A folder ``hgloc synth`` writes holds :data:`SYNTH_MARKER` (the list of its files), an
archive carries :data:`SYNTH_ZIP_COMMENT`; :func:`is_synthetic` tells (``prepare --depth``
takes the renderer's camera for such a scene). The constants live here, below the synth
package, because the readers may not import it; :mod:`hgloc.synth.writer` imports them.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

__all__ = ["SYNTH_MARKER", "SYNTH_ZIP_COMMENT", "is_synthetic"]

#: The file in every folder ``hgloc synth`` writes (:func:`hgloc.synth.writer.write_tree`):
#: a synthetic scene, and the files it holds.
SYNTH_MARKER = ".hgloc-synth.json"
#: The comment of every archive ``hgloc synth`` writes.
SYNTH_ZIP_COMMENT = b"hgloc synth: a synthetic scene"


def is_synthetic(path: str | os.PathLike) -> bool:
    """Return whether ``path`` is a scene ``hgloc synth`` wrote.

    That is a folder holding :data:`SYNTH_MARKER`, or an archive whose comment is
    :data:`SYNTH_ZIP_COMMENT` (the whole archive: a 12-Scenes ``<apt>.zip`` of synthetic
    rooms). Anything else, an unreadable archive included, is not.

    Args:
        path: a scene's folder, or an archive.
    """
    path = Path(path)
    if path.is_dir():
        return (path / SYNTH_MARKER).is_file()
    try:
        with zipfile.ZipFile(path) as z:
            return z.comment == SYNTH_ZIP_COMMENT
    except (OSError, zipfile.BadZipFile, ValueError):
        return False
