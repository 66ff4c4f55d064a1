"""File access shared by every dataset reader: folders and zip archives, read in place.

- :class:`Archive`: one zip file opened lazily and per process (a pickled archive reopens
  in the worker that uses it; no handle crosses a process boundary), with random access
  to *stored* nested archives (7-Scenes' ``seq-XX.zip``) through :class:`_Slice`.
- :class:`Tree` and its two layouts :class:`FolderTree` / :class:`ZipTree`: the files of
  one scene by relative name, whether extracted or inside an archive (Cambridge
  Landmarks' ``<Scene>.zip``, image folders of COLMAP projects and pose lists).

Member names of archives are only ever matched against expected names
(:func:`clean_member`), never joined to a filesystem path. Names that come from a dataset's
tables (pose lists, Cambridge ``dataset_*.txt``, COLMAP models) are checked by
:func:`image_name_problem` (a relative path of plain components) and, in folders, resolved
with their symlinks by :meth:`FolderTree.check`: nothing outside the image folder is read.
Scene names, which name the output folder ``--out/<scene>``, are single path components
(:func:`check_scene_name`). See ``docs/security.md``.
"""

from __future__ import annotations

import abc
import os
import re
import struct
import zipfile
from pathlib import Path

from hgloc.core.errors import DataError

__all__ = [
    "Archive",
    "FolderTree",
    "Tree",
    "ZipTree",
    "check_image_name",
    "check_inside",
    "check_scene_name",
    "clean_member",
    "find_scene_names",
    "image_name_problem",
    "zip_prefix",
]

_ZIP_ERRORS = (OSError, KeyError, zipfile.BadZipFile, ValueError, RuntimeError, EOFError)
_DRIVE = re.compile(r"^[A-Za-z]:")


def image_name_problem(name: str) -> str | None:
    r"""Return why ``name`` cannot be an image name relative to its root, or None.

    A name must be a relative path of plain components: not empty, not absolute (``/x``,
    ``C:x``), no ``..``, ``.`` or empty component, no NUL; ``\`` counts as a separator too
    (``..\x.png`` is refused), so that no name can step outside its root.

    Args:
        name: an image name as a dataset's table gives it (a non-string counts as empty).

    Returns:
        None for an acceptable name, else what is wrong with it as a phrase that follows
        ``image name 'NAME' is`` (``empty``, ``an absolute path``, ...).
    """
    if not isinstance(name, str) or not name:
        return "empty"
    if "\0" in name:
        return "a name with a NUL character"
    unified = name.replace("\\", "/")
    if unified.startswith("/") or _DRIVE.match(unified):
        return "an absolute path"
    if any(part in ("", ".", "..") for part in unified.split("/")):
        return "a path with a '..', '.' or empty component"
    return None


def check_image_name(name: str, where: str) -> str:
    """Return ``name`` when :func:`image_name_problem` finds nothing.

    Args:
        name: an image name as a dataset's table gives it.
        where: the file and line it comes from, the message's prefix.

    Raises:
        DataError: ``WHERE: image name 'NAME' is ...: not a relative path inside the image
            folder`` (``where`` names the file and line).
    """
    problem = image_name_problem(name)
    if problem is not None:
        raise DataError(
            f"{where}: image name {name!r} is {problem}: image names must be relative paths "
            "that stay inside the image folder"
        )
    return name


def check_scene_name(name, what: str = "scene name") -> str:
    r"""Return ``name`` when it is a single path component (it names ``--out/<name>``).

    Args:
        name: the scene name to check (a non-string is refused).
        what: what the name is, the message's prefix (``"archive X.zip: scene name"``).

    Raises:
        DataError: an empty name, ``.``, ``..``, or one holding ``/``, ``\`` or NUL.
    """
    if not isinstance(name, str) or name in ("", ".", "..") or any(c in name for c in "/\\\0"):
        raise DataError(
            f"{what} {name!r} is not a single folder name (no '/', '\\', '..', '.' or empty "
            "name): a scene is prepared into a child folder of --out named after it"
        )
    return name


def check_inside(root: str | os.PathLike, path: str | os.PathLike, label: str = "") -> Path:
    """Return ``path`` resolved (symlinks too) when it lies inside ``root`` (resolved).

    ``root`` itself counts as inside.

    Args:
        root: the folder that nothing outside of is read (a scene's folder).
        path: the file or folder about to be read.
        label: prefix of the error message (``"scene 'chess': "``).

    Raises:
        DataError: ``<label>PATH resolves to REAL, outside ROOT``.
    """
    real_root = Path(root).resolve()
    real = Path(path).resolve()
    if real != real_root and not real.is_relative_to(real_root):
        raise DataError(
            f"{label}{path} resolves to {real}, outside {real_root}: files outside the "
            "dataset's folder are never read"
        )
    return real


def clean_member(name: str) -> str:
    r"""Return a zip member name with ``\`` as ``/`` and no leading ``./`` or ``/``.

    Args:
        name: a member name as the archive stores it (``ZipInfo.filename``).
    """
    name = name.replace("\\", "/")
    while name.startswith("./"):
        name = name[2:]
    return name.lstrip("/")


def zip_prefix(names, stem: str, markers) -> str | None:
    """Return the folder inside an archive that holds one of ``markers`` (``chess/``), or None.

    The folder must be at the top (``<dir>/marker``) or the archive root; ``stem`` (the
    archive's name) wins when several folders qualify, then the root.

    Args:
        names: the archive's member names, cleaned (:func:`clean_member`).
        stem: the archive's file name without ``.zip``, preferred as the folder.
        markers: the file names that mark a scene folder (``TrainSplit.txt``, ...).

    Returns:
        The folder with a trailing ``/`` (``"chess/"``), ``""`` for the archive root, or None
        when no folder qualifies or several do and neither ``stem`` nor the root is one.
    """
    dirs = set()
    for clean in names:
        head, _, base = clean.rpartition("/")
        if base in markers and "/" not in head:
            dirs.add(head)
    for cand in (stem, ""):
        if cand in dirs:
            return f"{cand}/" if cand else ""
    return f"{sorted(dirs)[0]}/" if len(dirs) == 1 else None


class _Slice:
    """A read-only, seekable file over ``[start, start + size)`` of a file descriptor.

    Lets :class:`zipfile.ZipFile` read a *stored* nested archive in place with random access
    (``pread``, no shared position); seeking in a ``ZipExtFile`` instead re-reads from the
    start of the member on every backward seek.
    """

    def __init__(self, fd: int, start: int, size: int):
        self._fd, self._start, self._size, self._pos = fd, start, size, 0

    def seekable(self) -> bool:
        return True

    def readable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._pos

    def seek(self, offset: int, whence: int = 0) -> int:
        base = {0: 0, 1: self._pos, 2: self._size}[whence]
        self._pos = max(0, base + offset)
        return self._pos

    def read(self, n: int = -1) -> bytes:
        left = self._size - self._pos
        n = left if n is None or n < 0 else min(n, left)
        if n <= 0:
            return b""
        data = os.pread(self._fd, n, self._start + self._pos)
        self._pos += len(data)
        return data

    def close(self) -> None:
        pass


class Archive:
    """A zip archive opened lazily in each process that reads it."""

    def __init__(self, path: str | os.PathLike, label: str = ""):
        """Remember the archive; it is opened on the first read.

        Args:
            path: the archive.
            label: prefix of error messages (``"scene 'chess': "``).
        """
        self.path, self.label = Path(path), label
        self._zip = self._fd = self._pid = None
        self._nested: dict[str, zipfile.ZipFile] = {}

    def __getstate__(self) -> dict:
        """Return the state to pickle, without handles (the unpickled copy reopens them)."""
        return {**self.__dict__, "_zip": None, "_fd": None, "_pid": None, "_nested": {}}

    def _check_pid(self) -> None:
        if self._pid != os.getpid():  # a fork inherited handles: never share them
            self._zip, self._fd, self._nested, self._pid = None, None, {}, os.getpid()

    def zip(self) -> zipfile.ZipFile:
        """Return the open archive.

        Raises:
            DataError: ``<label>cannot open archive PATH: why``.
        """
        self._check_pid()
        if self._zip is None:
            try:
                self._zip = zipfile.ZipFile(self.path)
                self._fd = os.open(self.path, os.O_RDONLY)
            except (OSError, zipfile.BadZipFile, ValueError) as err:
                self._zip = None
                raise DataError(f"{self.label}cannot open archive {self.path}: {err}") from None
        return self._zip

    def infos(self) -> dict[str, zipfile.ZipInfo]:
        """Return ``{clean member name: ZipInfo}`` of every member."""
        return {clean_member(i.filename): i for i in self.zip().infolist()}

    def nested(self, member: str) -> zipfile.ZipFile:
        """Return the nested archive stored as ``member`` (opened once per process).

        Stored (uncompressed) members are read with random access straight from the outer
        file; compressed ones through a seekable stream, which works but is slower.

        Args:
            member: the nested archive's member name as the outer archive stores it
                (``ZipInfo.filename``, not cleaned), such as ``chess/seq-01.zip``.

        Raises:
            DataError: ``<label>broken sequence archive PATH:member: why``.
        """
        outer = self.zip()
        if member not in self._nested:
            try:
                info = outer.getinfo(member)
                if info.compress_type == zipfile.ZIP_STORED and not info.flag_bits & 1:
                    head = os.pread(self._fd, 30, info.header_offset)
                    if len(head) != 30 or head[:4] != b"PK\x03\x04":
                        raise zipfile.BadZipFile("bad local header")
                    name_len, extra_len = struct.unpack("<HH", head[26:30])
                    start = info.header_offset + 30 + name_len + extra_len
                    fileobj = _Slice(self._fd, start, info.compress_size)
                else:
                    fileobj = outer.open(member)
                self._nested[member] = zipfile.ZipFile(fileobj)
            except (OSError, zipfile.BadZipFile, ValueError, RuntimeError) as err:
                raise DataError(
                    f"{self.label}broken sequence archive {self.path}:{member}: {err}"
                ) from None
        return self._nested[member]

    def close(self) -> None:
        """Close the handles of this process (they reopen on the next read)."""
        for z in self._nested.values():
            z.close()
        if self._zip is not None and self._pid == os.getpid():
            self._zip.close()
            os.close(self._fd)
        self._zip, self._fd, self._nested = None, None, {}


class Tree(abc.ABC):
    """The files of one scene by relative name (``seq1/frame00001.png``)."""

    def __init__(self, path: str | os.PathLike, label: str = ""):
        """Remember where the files are; nothing is opened yet.

        Args:
            path: the folder, or the archive, that holds the files.
            label: prefix of error messages (``"scene 'chess': "``).
        """
        self.path, self.label = Path(path), label

    @abc.abstractmethod
    def stamp(self, rel: str) -> str | None:
        """Return ``size:mtime_ns`` (folders) or ``size:crc32`` (archives), None when absent.

        Args:
            rel: the file's name relative to the tree (``seq1/frame00001.png``).
        """

    @abc.abstractmethod
    def read(self, rel: str) -> bytes:
        """Return the bytes of file ``rel``.

        Args:
            rel: the file's name relative to the tree.

        Raises:
            DataError: naming the file, when it is absent, unreadable or may not be read.
        """

    @abc.abstractmethod
    def describe(self, rel: str) -> str:
        """Return a user-facing location of ``rel`` for messages.

        Args:
            rel: a file's name relative to the tree.
        """

    def check(self, rel: str) -> None:
        """Raise :class:`DataError` (saying why, not where) when ``rel`` may not be read.

        Here: a name that is not a plain relative path (:func:`image_name_problem`); layouts
        may refuse more.

        Args:
            rel: a file's name relative to the tree, as a dataset's table gives it.
        """
        problem = image_name_problem(rel)
        if problem is not None:
            raise DataError(
                f"image name {rel!r} is {problem}: image names must be relative paths that "
                "stay inside the image folder"
            )

    def read_text(self, rel: str) -> str | None:
        """Return a text file (UTF-8, BOM dropped, undecodable bytes replaced), None when absent.

        Args:
            rel: the file's name relative to the tree.
        """
        if self.stamp(rel) is None:
            return None
        data = self.read(rel)
        return data.decode("utf-8-sig", errors="replace")

    def close(self) -> None:  # noqa: B027 - a no-op for folders
        """Close open handles (they reopen on the next read)."""


class FolderTree(Tree):
    """Files under a folder."""

    layout = "folder"

    def check(self, rel):
        """Refuse what :meth:`Tree.check` refuses, and a file that resolves outside the folder.

        Args:
            rel: a file's name relative to the folder; symlinks are followed to decide.

        Raises:
            DataError: saying why, not where.
        """
        super().check(rel)
        real_root = self.path.resolve()
        real = (self.path / rel).resolve()
        if not real.is_relative_to(real_root):
            raise DataError(
                f"image {rel!r} resolves to {real}, outside the image folder {real_root} "
                "(a symlink out of it): files outside the dataset's folder are never read"
            )

    def stamp(self, rel):
        """Return ``size:mtime_ns`` of a regular file, None when absent or refused by :meth:`check`.

        Args:
            rel: the file's name relative to the folder.
        """
        try:
            self.check(rel)
            st = (self.path / rel).stat()
        except (OSError, DataError):
            return None
        return f"{st.st_size}:{st.st_mtime_ns}" if os.path.isfile(self.path / rel) else None

    def read(self, rel):
        """Return the bytes of file ``rel``, after :meth:`check`.

        Args:
            rel: the file's name relative to the folder.

        Raises:
            DataError: ``<label>PATH: why`` (refused), ``missing file PATH`` or ``cannot read``.
        """
        path = self.path / rel
        try:
            self.check(rel)
        except DataError as err:
            raise DataError(f"{self.label}{path}: {err}") from None
        try:
            return path.resolve().read_bytes()
        except FileNotFoundError:
            raise DataError(f"{self.label}missing file {path}") from None
        except OSError as err:
            raise DataError(f"{self.label}cannot read {path}: {err.strerror or err}") from None

    def describe(self, rel):
        """Return the file's path, ``FOLDER/rel``.

        Args:
            rel: a file's name relative to the folder.
        """
        return str(self.path / rel)


class ZipTree(Tree):
    """Files under ``prefix`` inside an archive, read in place (nothing is extracted)."""

    layout = "zip"

    def __init__(self, path, prefix: str = "", label: str = ""):
        """Remember the archive and prefix; the archive is opened on the first read.

        Args:
            path: the archive.
            prefix: the folder inside the archive that holds the files, with a trailing ``/``
                (``"KingsCollege/"``), or ``""`` for the archive root (:func:`zip_prefix`).
            label: prefix of error messages (``"scene 'chess': "``).
        """
        super().__init__(path, label)
        self.prefix = prefix
        self.archive = Archive(path, label)
        self._index: dict[str, zipfile.ZipInfo] | None = None

    def __getstate__(self) -> dict:
        """Return the state to pickle, without the member index (rebuilt on use)."""
        return {**self.__dict__, "_index": None}

    def index(self) -> dict[str, zipfile.ZipInfo]:
        """Return ``{relative name: ZipInfo}`` of the members under the prefix."""
        if self._index is None:
            n = len(self.prefix)
            self._index = {
                clean[n:]: info
                for clean, info in self.archive.infos().items()
                if clean.startswith(self.prefix)
                and not clean.endswith("/")
                and image_name_problem(clean[n:]) is None  # "../x" members never match
            }
        return self._index

    def stamp(self, rel):
        """Return ``size:crc32`` (CRC in 8 hex digits) of member ``prefix + rel``, None when absent.

        Args:
            rel: the file's name relative to the prefix.
        """
        info = self.index().get(rel)
        return None if info is None else f"{info.file_size}:{info.CRC:08x}"

    def read(self, rel):
        """Return the bytes of member ``prefix + rel``, read in place.

        Args:
            rel: the file's name relative to the prefix.

        Raises:
            DataError: ``<label>missing file ARCHIVE:member`` or ``cannot read ...: why``.
        """
        info = self.index().get(rel)
        if info is None:
            raise DataError(f"{self.label}missing file {self.describe(rel)}")
        try:
            return self.archive.zip().read(info)
        except DataError:
            raise
        except _ZIP_ERRORS as err:
            raise DataError(f"{self.label}cannot read {self.describe(rel)}: {err}") from None

    def describe(self, rel):
        """Return ``ARCHIVE:prefix/rel``, the member's location.

        Args:
            rel: a file's name relative to the prefix.
        """
        return f"{self.path}:{self.prefix}{rel}"

    def close(self):
        """Close the archive's handles of this process (they reopen on the next read)."""
        self.archive.close()


def find_scene_names(root, dataset: str, is_scene_dir, is_scene_zip) -> list[str]:
    """Return the sorted names of the scenes under ``root``: folders and ``<name>.zip`` archives.

    A ``root`` that is itself a scene folder gives its own name; every name is checked by
    :func:`check_scene_name`.

    Args:
        root: the dataset's folder.
        dataset: the dataset's name for messages (``7-Scenes``, ``Cambridge Landmarks``).
        is_scene_dir: ``is_scene_dir(path) -> bool``, whether a folder holds a scene of this
            dataset.
        is_scene_zip: ``is_scene_zip(path) -> bool``, whether a ``.zip`` archive holds one.

    Raises:
        DataError: ``root`` is not a folder (``dataset`` names the kind of root).
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{dataset} root {root} is not a folder")
    if is_scene_dir(root):
        return [check_scene_name(root.resolve().name, f"{dataset} root {root}: scene name")]
    names = set()
    for entry in sorted(root.iterdir()):
        if entry.is_dir() and is_scene_dir(entry):
            names.add(check_scene_name(entry.name, f"{entry}: scene name"))
        elif entry.is_file() and entry.suffix.lower() == ".zip" and is_scene_zip(entry):
            names.add(check_scene_name(entry.stem, f"archive {entry}: scene name"))
    return sorted(names)
