"""7-Scenes' official archives, read in place.

Each ``<scene>.zip`` nests one ``seq-XX.zip`` per sequence.
"""

from __future__ import annotations

import re
import zipfile
from pathlib import Path

from hgloc.core.errors import DataError
from hgloc.data.readers.access import Archive, clean_member, zip_prefix
from hgloc.data.readers.sevenscenes.layout import (
    FRAME_RE,
    SPLIT_FILES,
    SevenScenesSource,
    group_frames,
    sequence_dirname,
)

__all__ = ["ZipScene", "is_scene_zip"]

_SEQ_DIR_RE = re.compile(r"^seq-(\d+)$")
_SEQ_ZIP_RE = re.compile(r"^seq-(\d+)\.zip$")


class ZipScene(SevenScenesSource):
    """A scene as the official archive ``ROOT/<scene>.zip``, read in place without extraction.

    The archive holds ``<scene>/TrainSplit.txt``, ``<scene>/TestSplit.txt`` and one nested
    ``<scene>/seq-XX.zip`` per sequence (an already-extracted ``<scene>/seq-XX/`` inside the
    archive is accepted too). Nested archives stored without compression (as the official
    ones) are read with random access; compressed ones through a seekable stream, slower.
    """

    layout = "zip"

    def __init__(self, path: Path, name: str):
        """Open the archive and index its sequences (nested archives are opened on use).

        Args:
            path: the scene's archive ``ROOT/<scene>.zip``.
            name: scene name; the folder named so is preferred inside the archive.

        Raises:
            DataError: the archive cannot be opened, or holds no split file.
        """
        super().__init__(path, name)
        self.archive = Archive(path, f"scene {name!r}: ")
        infos = self.archive.infos()
        self.prefix = zip_prefix(infos, name, SPLIT_FILES.values())
        if self.prefix is None:
            raise DataError(f"{self.path}: no TrainSplit.txt or TestSplit.txt in the archive")
        # seq -> member of its nested archive (or None when extracted inside the outer zip)
        self.sequences: dict[int, str | None] = {}
        flat: dict[int, list] = {}
        for clean, info in infos.items():
            if not clean.startswith(self.prefix):
                continue
            parts = clean[len(self.prefix) :].split("/")
            if len(parts) == 1 and (m := _SEQ_ZIP_RE.match(parts[0])):
                self.sequences[int(m.group(1))] = info.filename
            elif (
                len(parts) == 2 and (m := _SEQ_DIR_RE.match(parts[0])) and FRAME_RE.match(parts[1])
            ):
                flat.setdefault(int(m.group(1)), []).append((parts[1], info))
        self._flat = {s: v for s, v in flat.items() if s not in self.sequences}
        for s in self._flat:
            self.sequences[s] = None

    def close(self):
        """Close the archive's handles of this process (they reopen on the next read)."""
        self.archive.close()

    def _read_text(self, name):
        try:
            data = self.archive.zip().read(self.prefix + name)
            return data.decode("utf-8-sig", errors="replace")
        except KeyError:
            return None
        except DataError:
            raise
        except (OSError, zipfile.BadZipFile, ValueError) as err:
            raise DataError(
                f"scene {self.name!r}: cannot read {self.describe(name=name)}: {err}"
            ) from None

    def has_sequence(self, seq):
        """Return whether the archive holds sequence ``seq`` (nested ``seq-XX.zip`` or folder).

        Args:
            seq: sequence number (``1`` for ``seq-01``).
        """
        return seq in self.sequences

    def _sequence_files(self, seq):
        if self.sequences[seq] is None:
            infos = self._flat[seq]
            names = [(base, info.filename) for base, info in infos]
            stamps = {info.filename: f"{info.file_size}:{info.CRC:08x}" for _, info in infos}
        else:
            sdir = sequence_dirname(seq)
            allowed = {"", sdir, self.prefix + sdir}
            names, stamps = [], {}
            for info in self.archive.nested(self.sequences[seq]).infolist():
                clean = clean_member(info.filename)
                head, _, base = clean.rpartition("/")
                if head in allowed and FRAME_RE.match(base):
                    names.append((base, info.filename))
                    stamps[info.filename] = f"{info.file_size}:{info.CRC:08x}"
        return group_frames(names, self.describe(name=sequence_dirname(seq))), stamps

    def read(self, rec, kind):
        """Return the bytes of file ``kind`` of ``rec``, read in place.

        Args:
            rec: a frame listed by :meth:`list_split`.
            kind: ``color``, ``depth`` or ``pose``.

        Raises:
            DataError: naming the member, when the archive or the member cannot be read.
        """
        member = getattr(rec, kind)
        try:
            nested = self.sequences.get(rec.seq)
            z = self.archive.zip() if nested is None else self.archive.nested(nested)
            return z.read(member)
        except DataError:
            raise
        except (OSError, KeyError, zipfile.BadZipFile, ValueError, RuntimeError, EOFError) as err:
            raise DataError(
                f"scene {self.name!r}: cannot read {self.describe(rec, kind)}: {err}"
            ) from None

    def describe(self, rec=None, kind="color", name=""):
        """Return a file's location in the archive, for messages.

        ``ARCHIVE:NESTED:member`` for a file of a nested sequence archive (``NESTED`` its
        member name, ``chess/seq-01.zip``), ``ARCHIVE:member`` for one extracted inside the
        archive, ``ARCHIVE:PREFIXname`` for ``name``.

        Args:
            rec: the frame whose file is meant, or None to name ``name`` instead.
            kind: which file of ``rec``: ``color``, ``depth`` or ``pose``.
            name: a name relative to the scene's folder in the archive, used when ``rec`` is
                None.
        """
        if rec is None:
            return f"{self.path}:{self.prefix}{name}"
        member = self.sequences.get(rec.seq)
        inner = f"{member}:" if member else ""
        return f"{self.path}:{inner}{rec.name(kind)}"


def is_scene_zip(path: Path) -> bool | None:
    """Return whether an archive is a 7-Scenes scene, None when it cannot be read.

    Args:
        path: a ``.zip`` file; it is a scene when it holds a split file at its root or in one
            top-level folder.
    """
    try:
        with zipfile.ZipFile(path) as z:
            names = [clean_member(n) for n in z.namelist()]
    except (OSError, zipfile.BadZipFile, ValueError):
        return None
    return zip_prefix(names, path.stem, SPLIT_FILES.values()) is not None
