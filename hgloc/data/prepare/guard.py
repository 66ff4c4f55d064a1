"""Writing a file through a full disk without crashing HDF5: :class:`GuardedFile`."""

from __future__ import annotations

import os
from collections.abc import Callable

__all__ = ["GuardedFile"]


class GuardedFile:
    """The file object h5py writes a shard through (its ``fileobj`` driver).

    HDF5 must never see a failed write: closing a file after one crashes the process (a
    segfault at close or at exit, seen with h5py 3.16 / HDF5 2.0 on a full disk). So the
    first ``OSError`` (ENOSPC...) is kept in :attr:`error`; from then on writes go to memory
    (reads are served from there, so HDF5 stays consistent) until the file is closed and
    :meth:`check` raises the error. The shard writer checks after every frame, so little
    more than one frame and HDF5's caches is held in memory.
    """

    def __init__(self, fd: int):
        """Wrap an open file descriptor, positioned at offset 0.

        Args:
            fd: a descriptor opened for reading and writing (``os.O_RDWR``); the caller
                keeps it and closes it after the HDF5 file is closed.
        """
        self.fd, self.pos = fd, 0
        self.error: OSError | None = None
        self._mem: list[tuple[int, bytes]] = []  # writes after the failure, in order
        self._size = 0  # logical file size after the failure
        self._disk = 0  # bytes of the file on disk still valid after the failure

    def check(self) -> None:
        """Raise the write error met so far, if any."""
        if self.error is not None:
            raise self.error

    def _fail(self, err: OSError) -> None:
        if self.error is None:
            self.error = err
            self._size = self._disk = os.fstat(self.fd).st_size

    def seek(self, offset: int, whence: int = 0) -> int:
        """Move the position, as ``io.IOBase.seek``; return the new position.

        Args:
            offset: bytes from the reference point ``whence`` selects.
            whence: 0 from the start, 1 from the current position, 2 from the end (the end
                includes what went to memory after a failure).
        """
        if whence == 0:
            self.pos = offset
        elif whence == 1:
            self.pos += offset
        else:
            self.pos = self._eof() + offset
        return self.pos

    def tell(self) -> int:
        """Return the current position in bytes."""
        return self.pos

    def _eof(self) -> int:
        return os.fstat(self.fd).st_size if self.error is None else self._size

    def write(self, data) -> int:
        """Write ``data`` at the position, to disk or (after a failure) to memory.

        Never raises an ``OSError``: the first one is kept in :attr:`error`.

        Args:
            data: a bytes-like object.

        Returns:
            ``len(data)`` in bytes, always (HDF5 sees every write succeed).
        """
        view = memoryview(data).cast("B")
        n = len(view)
        if self.error is None:
            try:
                done = 0
                while done < n:
                    done += _pwrite(self.fd, view[done:], self.pos + done)
            except OSError as err:
                self._fail(err)
        if self.error is not None:
            self._mem.append((self.pos, bytes(view)))
            self._size = max(self._size, self.pos + n)
        self.pos += n
        return n

    def readinto(self, buf) -> int:
        """Read into ``buf`` from the position, the memory-held writes overlaid after a failure.

        Args:
            buf: a writable bytes-like object; up to ``len(buf)`` bytes are read.

        Returns:
            The number of bytes read (fewer than ``len(buf)`` at the end of the file).
        """
        view = memoryview(buf).cast("B")
        start = self.pos
        if self.error is None:
            got = _pread_into(self.fd, view, start)
        else:
            end = min(start + len(view), self._size)
            got = max(0, end - start)
            on_disk = _pread_into(self.fd, view[: max(0, min(end, self._disk) - start)], start)
            view[on_disk:got] = bytes(got - on_disk)
            for off, data in self._mem:
                lo, hi = max(off, start), min(off + len(data), end)
                if lo < hi:
                    view[lo - start : hi - start] = data[lo - off : hi - off]
        self.pos += got
        return got

    def read(self, n: int = -1) -> bytes:
        """Return up to ``n`` bytes from the position.

        Args:
            n: the most bytes to read; negative or None: up to the end of the file.
        """
        n = max(self._eof() - self.pos, 0) if n is None or n < 0 else n
        buf = bytearray(n)
        return bytes(buf[: self.readinto(buf)])

    def truncate(self, size: int | None = None) -> int:
        """Resize the file to ``size`` bytes (in memory after a failure); return the size.

        Args:
            size: the new size in bytes; None: the current position.
        """
        size = self.pos if size is None else size
        if self.error is None:
            try:
                os.ftruncate(self.fd, size)
                return size
            except OSError as err:
                self._fail(err)
        self._size, self._disk = size, min(self._disk, size)
        self._mem = [(o, d[: size - o]) for o, d in self._mem if o < size]
        return size

    def flush(self) -> None:
        """Do nothing: every write went to the OS (or to memory) already."""
        pass  # unbuffered: every write went to the OS already

    def readable(self) -> bool:
        """Return True: the file can be read."""
        return True

    def writable(self) -> bool:
        """Return True: the file can be written."""
        return True

    def seekable(self) -> bool:
        """Return True: the file supports :meth:`seek`."""
        return True


_pwrite: Callable[[int, memoryview, int], int] = os.pwrite  # patched by the tests


def _pread_into(fd: int, view: memoryview, offset: int) -> int:
    """Read into ``view`` from ``offset`` until it is full or the file ends; return the count."""
    done = 0
    while done < len(view):
        n = os.preadv(fd, [view[done:]], offset + done)
        if n == 0:
            break
        done += n
    return done
