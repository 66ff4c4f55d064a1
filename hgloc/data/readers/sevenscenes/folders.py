"""A 7-Scenes scene extracted to folders: ``ROOT/<scene>/seq-XX/frame-XXXXXX.*``."""

from __future__ import annotations

import os

from hgloc.core.errors import DataError
from hgloc.data.readers.access import check_inside
from hgloc.data.readers.sevenscenes.layout import (
    FRAME_RE,
    SPLIT_FILES,
    SevenScenesSource,
    group_frames,
    sequence_dirname,
)

__all__ = ["FolderScene", "is_scene_dir"]


class FolderScene(SevenScenesSource):
    """A scene extracted to ``ROOT/<scene>/`` (``seq-XX/frame-XXXXXX.*`` files)."""

    layout = "folder"

    def _read_text(self, name: str) -> str | None:
        p = self.path / name
        if not p.is_file():
            return None
        real = check_inside(self.path, p, f"scene {self.name!r}: ")
        try:
            return real.read_bytes().decode("utf-8-sig", errors="replace")
        except OSError as err:
            raise DataError(
                f"scene {self.name!r}: cannot read {p}: {err.strerror or err}"
            ) from None

    def has_sequence(self, seq: int) -> bool:
        """Return whether the folder ``seq-XX`` of sequence ``seq`` exists.

        Args:
            seq: sequence number (``1`` for ``seq-01``).
        """
        return (self.path / sequence_dirname(seq)).is_dir()

    def _sequence_files(self, seq):
        sdir = sequence_dirname(seq)
        names, stamps = [], {}
        with os.scandir(self.path / sdir) as it:
            for entry in it:
                if FRAME_RE.match(entry.name) and entry.is_file():
                    rel = f"{sdir}/{entry.name}"
                    st = entry.stat()
                    stamps[rel] = f"{st.st_size}:{st.st_mtime_ns}"
                    names.append((entry.name, rel))
        return group_frames(names, self.describe(name=sdir)), stamps

    def read(self, rec, kind):
        """Return the bytes of file ``kind`` of ``rec``; nothing outside the scene folder is read.

        Args:
            rec: a frame listed by :meth:`list_split`.
            kind: ``color``, ``depth`` or ``pose``.

        Raises:
            DataError: the file resolves outside the scene folder, or cannot be read.
        """
        path = self.path / rec.name(kind)
        real = check_inside(self.path, path, f"scene {self.name!r}: ")  # no symlink out
        try:
            return real.read_bytes()
        except OSError as err:
            raise DataError(
                f"scene {self.name!r}: cannot read {path}: {err.strerror or err}"
            ) from None

    def describe(self, rec=None, kind="color", name=""):
        """Return the path of file ``kind`` of ``rec`` (or of ``name``) in the scene folder.

        Args:
            rec: the frame whose file is meant, or None to name ``name`` instead.
            kind: which file of ``rec``: ``color``, ``depth`` or ``pose``.
            name: a name relative to the scene folder, used when ``rec`` is None.
        """
        return str(self.path / (rec.name(kind) if rec is not None else name))


def is_scene_dir(path) -> bool:
    """Return whether ``path`` is a scene folder (it holds a split file).

    Args:
        path: a folder (a ``pathlib.Path``).
    """
    return any((path / f).is_file() for f in SPLIT_FILES.values())
