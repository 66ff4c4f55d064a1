"""hgloc.core.locks: folder locks held by live processes, released on exit or kill, not inherited."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from hgloc.core.atomic import (
    pid_alive,
)
from hgloc.core.errors import FolderBusyError, HglocError
from hgloc.core.locks import LOCK_NAME, folder_lock
from tests.helpers import REPO

ENV = {**os.environ, "PYTHONPATH": str(REPO)}


_HOLD = """
import os, sys, time
from hgloc.core.locks import folder_lock
with folder_lock(sys.argv[1]):
    print("locked", flush=True)
    if sys.argv[2] == "fork-and-die":
        child = os.fork()
        if child == 0:
            time.sleep(60)
            os._exit(0)
        print(child, flush=True)
        os.kill(os.getpid(), 9)
    time.sleep(60)
"""


def _holder(folder: Path, mode: str = "hold") -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(_HOLD), str(folder), mode],
        env=ENV,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_lock_busy_names_holder_and_is_released_on_exit(tmp_path):
    folder = tmp_path / "out" / "chess"
    with folder_lock(folder) as lock:
        assert lock == folder / LOCK_NAME and lock.is_file()
        proc = subprocess.run(
            [
                sys.executable,
                "-c",
                f"from hgloc.core.locks import folder_lock\nfolder_lock({str(folder)!r}).__enter__()",
            ],
            env=ENV,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 1
        assert "FolderBusyError" in proc.stderr
        assert (
            f"{folder} is being prepared by another process (pid {os.getpid()} on "
            f"{socket.gethostname()}); wait for it or use another --out"
        ) in proc.stderr
    assert not (folder / LOCK_NAME).exists()  # removed on a normal exit
    with folder_lock(folder):  # and free again
        pass


def test_lock_released_when_holder_is_killed(tmp_path):
    folder = tmp_path / "scene"
    proc = _holder(folder)
    try:
        with pytest.raises(FolderBusyError, match=f"pid {proc.pid} on"):
            with folder_lock(folder):
                pass
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert (folder / LOCK_NAME).exists()  # left behind by kill -9, but not held
    with folder_lock(folder, doing="written", hint="x"):
        pass


def test_forked_children_do_not_keep_the_lock(tmp_path):
    folder = tmp_path / "scene"
    proc = _holder(folder, "fork-and-die")
    child = int(proc.stdout.readline())
    try:
        proc.wait(timeout=60)
        assert proc.returncode == -9 and pid_alive(child)
        deadline = time.time() + 10
        while True:  # the child is alive, the killed parent's lock must be free
            try:
                with folder_lock(folder):
                    break
            except FolderBusyError:
                assert time.time() < deadline, "a forked child kept its parent's lock"
                time.sleep(0.1)
    finally:
        os.kill(child, signal.SIGKILL)


def test_lock_on_a_folder_under_a_file(tmp_path):
    (tmp_path / "f").write_text("")
    with pytest.raises(HglocError, match="is a regular file"):
        with folder_lock(tmp_path / "f" / "scene"):
            pass
