"""hgloc.core.progress: progress display (bars on a terminal, plain lines in logs)."""

from __future__ import annotations

import io

import pytest


class _Stream(io.StringIO):
    def __init__(self, tty: bool):
        super().__init__()
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


def test_progress_modes():
    from hgloc.core.progress import progress_mode

    assert progress_mode("auto", _Stream(True)) == "bar"
    assert progress_mode("auto", _Stream(False)) == "off"
    assert progress_mode(True, _Stream(False)) == "off"
    assert progress_mode(False) == "off" and progress_mode(None) == "off"
    assert progress_mode("lines") == "lines" and progress_mode("bar", _Stream(False)) == "bar"
    with pytest.raises(ValueError, match="unknown progress mode"):
        progress_mode("fancy")


def test_progress_writes_no_carriage_returns_off_a_terminal():
    from hgloc.core.progress import progress

    log = _Stream(False)
    assert list(progress(range(50), mode="auto", desc="x", file=log)) == list(range(50))
    assert log.getvalue() == ""
    log = _Stream(False)
    bar = progress(range(50), mode="lines", desc="epoch 1", unit="batch", file=log, interval=0)
    for _ in bar:
        bar.set_postfix(loss=0.5)
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue() and len(lines) == 50
    assert lines[-1].startswith("epoch 1: 50/50 (100%) [") and lines[-1].endswith("loss=0.5")
    log = _Stream(False)
    with progress(total=10, mode="lines", desc="prep", file=log, interval=3600) as p:
        for _ in range(10):
            p.update(1)
    assert log.getvalue().splitlines() == [log.getvalue().splitlines()[0]]  # one line at the end
    assert log.getvalue().startswith("prep: 10/10 (100%)")
    tty = _Stream(True)
    for _ in progress(range(3), mode="auto", desc="bar", file=tty):
        pass
    assert "\r" in tty.getvalue()  # a real bar on a terminal
