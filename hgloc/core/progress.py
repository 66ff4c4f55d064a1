"""Progress display for long work: ``--progress auto|bar|lines|off``.

tqdm bars on a terminal, plain lines in logs.
"""

from __future__ import annotations

import contextlib
import time

from hgloc.core.options import option

__all__ = [
    "LINE_INTERVAL",
    "PROGRESS_MODES",
    "as_mode",
    "progress",
    "progress_mode",
    "progress_option",
]

#: ``--progress`` values: ``auto`` (a bar when the bar's stream, stderr, is a terminal,
#: else nothing), ``bar`` (always a tqdm bar), ``lines`` (a plain line every
#: :data:`LINE_INTERVAL` seconds and one at the end: for logs), ``off``.
PROGRESS_MODES = ("auto", "bar", "lines", "off")
#: Seconds between two lines of ``--progress lines``.
LINE_INTERVAL = 30.0


def progress_option(*, no_progress: bool = False, cli: bool = True):
    """Return the ``progress`` field of a command's config: ``--progress`` (a mode).

    The modes are :data:`PROGRESS_MODES`; the default is ``auto``.

    Args:
        no_progress: also accept ``--no-progress`` (the switch of hgloc 0.1), meaning
            ``--progress off``.
        cli: False for a setting only the Python API sets.
    """
    switches = {"--no-progress": ("off", "hide progress bars (same as --progress off)")}
    return option(
        "auto",
        choices=PROGRESS_MODES,
        help="progress display on stderr: auto = a bar when stderr is a terminal, else none; "
        "bar; lines (a plain line every 30 s, for logs); off",
        switches=switches if no_progress else None,
        cli=cli,
    )


def as_mode(value) -> str:
    """Return the :data:`PROGRESS_MODES` value of a ``progress`` setting.

    True (the boolean setting of hgloc 0.1 and of config.json files it wrote) is ``auto``,
    False or None ``off``.

    Args:
        value: a mode of :data:`PROGRESS_MODES`, or a boolean or None (the old setting).

    Raises:
        ValueError: an unknown mode.
    """
    if value is True:
        return "auto"
    if value is False or value is None:
        return "off"
    if value not in PROGRESS_MODES:
        raise ValueError(f"unknown progress mode {value!r}: expected {', '.join(PROGRESS_MODES)}")
    return value


def progress_mode(mode="auto", stream=None) -> str:
    """Return ``"bar"``, ``"lines"`` or ``"off"`` for a ``--progress`` value.

    ``auto`` is ``bar`` when ``stream`` (default ``sys.stderr``, where bars are drawn) is a
    terminal and ``off`` otherwise, so a log never receives carriage-return frames. For
    callers with a boolean ``progress`` setting, True means ``auto`` and False or None
    ``off``.

    Args:
        mode: a ``--progress`` value (:data:`PROGRESS_MODES`), or a boolean or None.
        stream: the stream whose being a terminal decides ``auto``; None is ``sys.stderr``.

    Raises:
        ValueError: an unknown mode.
    """
    import sys

    mode = as_mode(mode)
    if mode != "auto":
        return mode
    stream = sys.stderr if stream is None else stream
    try:
        tty = bool(stream.isatty())
    except (AttributeError, ValueError, OSError):  # closed or not a real file
        tty = False
    return "bar" if tty else "off"


def progress(
    iterable=None,
    *,
    mode="auto",
    desc: str | None = None,
    total: int | None = None,
    unit: str = "it",
    leave: bool = False,
    file=None,
    interval: float = LINE_INTERVAL,
    **tqdm_kwargs,
):
    """Wrap ``iterable`` (or count ``update()`` calls) with progress shown in ``mode``.

    A drop-in for ``tqdm(iterable, desc=..., total=..., unit=..., leave=..., disable=...)``:
    the object returned iterates, and has ``update``, ``set_postfix``, ``set_description``,
    ``close`` and works as a context manager, in every mode. ``bar`` is tqdm (extra keyword
    arguments go to it); ``off`` is tqdm disabled; ``lines`` prints
    ``desc: n/total (p%) [elapsed, rate unit/s] postfix`` to ``file`` (default stderr) at
    most every ``interval`` seconds and once at the end.

    Args:
        iterable: what to iterate; None for a counter advanced by ``update(n)``.
        mode: a ``--progress`` value (:data:`PROGRESS_MODES`; :func:`progress_mode`).
        desc: the label before the count; None for none.
        total: the expected number of items; None takes ``len(iterable)`` where it has one.
        unit: the items' name in the rate (``"it"``, ``"img"``).
        leave: keep the finished tqdm bar on screen (``bar`` only).
        file: the stream written to; None is stderr.
        interval: seconds between two lines in ``lines`` mode.
        **tqdm_kwargs: further keyword arguments for tqdm (``bar`` and ``off`` only).
    """
    resolved = progress_mode(mode, file)
    if resolved == "lines":
        return _ProgressLines(
            iterable, desc=desc, total=total, unit=unit, file=file, interval=interval
        )
    from tqdm.auto import tqdm

    return tqdm(
        iterable,
        desc=desc,
        total=total,
        unit=unit,
        leave=leave,
        file=file,
        disable=resolved == "off",
        **tqdm_kwargs,
    )


class _ProgressLines:
    """``--progress lines``: tqdm's interface, printing whole lines (no carriage returns)."""

    def __init__(
        self, iterable=None, *, desc=None, total=None, unit="it", file=None, interval=LINE_INTERVAL
    ):
        if total is None and iterable is not None:
            with contextlib.suppress(TypeError):
                total = len(iterable)
        self.iterable, self.desc, self.total, self.unit = iterable, desc, total, unit
        self.file, self.interval = file, float(interval)
        self.n, self.postfix, self._shown = 0, "", 0
        self._start = self._last = time.monotonic()
        self._closed = False

    def __iter__(self):
        try:
            for item in self.iterable:
                yield item
                self.update(1)
        finally:
            self.close()

    def __len__(self) -> int:
        return self.total if self.total is not None else len(self.iterable)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def update(self, n: int = 1) -> None:
        self.n += n
        now = time.monotonic()
        if now - self._last >= self.interval:
            self._last = now
            self._print(now)

    def set_postfix(self, ordered_dict=None, refresh: bool = True, **kwargs) -> None:
        items = {**(ordered_dict or {}), **kwargs}
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_postfix_str(self, s: str = "", refresh: bool = True) -> None:
        self.postfix = str(s)

    def set_description(self, desc: str | None = None, refresh: bool = True) -> None:
        self.desc = desc

    def refresh(self) -> None:
        pass

    @staticmethod
    def write(s: str, file=None, end: str = "\n") -> None:
        import sys

        print(s, end=end, file=file or sys.stdout, flush=True)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self.n != self._shown:
                self._print(time.monotonic())

    def _print(self, now: float) -> None:
        import sys

        self._shown = self.n
        elapsed = now - self._start
        count = (
            f"{self.n}/{self.total} ({100 * self.n / self.total:.0f}%)"
            if self.total
            else f"{self.n}"
        )
        rate = f"{self.n / elapsed:.1f} {self.unit}/s" if elapsed > 0 else f"- {self.unit}/s"
        line = f"{self.desc + ': ' if self.desc else ''}{count} [{elapsed:.0f}s, {rate}]"
        print(
            line + (f" {self.postfix}" if self.postfix else ""),
            file=self.file or sys.stderr,
            flush=True,
        )
