"""prepare() fails loudly and never loses a file: concurrent runs, stale temps, full disk,
files it did not make, absurd --image-size, --out under a regular file."""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers import dead_pid, temps
from scene_tree import read_manifest
from test_prepare import OPTS, assert_same_shards, comparable

import hgloc.data.prepare.guard as G
from hgloc.cli.main import main
from hgloc.data.prepare.pipeline import prepare
from hgloc.errors import DiskFullError, FolderBusyError, HglocError
from hgloc.locks import LOCK_NAME, folder_lock

REPO = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(REPO)}
CLI_OPTS = ["--workers", "0", "--frames-per-shard", "3", "--depth", "--no-progress"]


def cli(root: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    """``hgloc prepare`` in a new process (as a user runs it)."""
    cmd = [
        sys.executable,
        "-m",
        "hgloc.cli.main",
        "prepare",
        "--root",
        str(root),
        "--out",
        str(out),
    ]
    return subprocess.run(
        cmd + CLI_OPTS + list(extra), env=ENV, capture_output=True, text=True, timeout=300
    )


def digests(folder: Path) -> dict:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


# -- two runs on one output folder --------------------------------------------------------


def test_held_lock_makes_prepare_fail_at_once(folder_root, tmp_path):
    out = tmp_path / "out"
    with folder_lock(out / "chess"):
        proc = cli(folder_root, out)
        left = sorted(p.name for p in (out / "chess").iterdir())
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.strip() == (
        f"hgloc prepare: error: {out / 'chess'} is being prepared by another process "
        f"(pid {os.getpid()} on {socket.gethostname()}); wait for it or use another --out"
    )
    assert left == [LOCK_NAME]  # nothing was written or removed


_SLOW = """
import sys, time
from pathlib import Path
import hgloc.data.prepare.pipeline as P
import hgloc.data.prepare.workers as W
go = Path(sys.argv[3])
work = W._work
def waiting(*args):  # hold the first run mid-shard (its temp file open) until told to go
    deadline = time.time() + 200
    while not go.exists():
        if time.time() > deadline:
            raise SystemExit("never told to go")
        time.sleep(0.05)
    return work(*args)
W._work = waiting
P.prepare(sys.argv[1], sys.argv[2], workers=0, frames_per_shard=3, depth=True, progress=False)
"""


def test_two_concurrent_runs_second_fails_first_unharmed(folder_root, tmp_path, prepared):
    out, go = tmp_path / "out", tmp_path / "go"
    first = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(_SLOW), str(folder_root), str(out), str(go)],
        env=ENV,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        lock, deadline = out / "chess" / LOCK_NAME, time.time() + 120
        while not (lock.is_file() and f'"pid": {first.pid}' in lock.read_text()):
            assert first.poll() is None and time.time() < deadline, "first run never locked"
            time.sleep(0.05)
        while not temps(out / "chess"):  # the first run is writing its first shard
            assert first.poll() is None and time.time() < deadline
            time.sleep(0.05)
        mine = temps(out / "chess")
        second = cli(folder_root, out)
        assert second.returncode == 1
        assert f"is being prepared by another process (pid {first.pid} on " in second.stderr
        assert "Traceback" not in second.stderr
        assert temps(out / "chess") == mine  # the first run's temp file was left alone
        go.touch()
        assert first.wait(timeout=200) == 0, first.stderr.read()
    finally:
        go.touch()
        if first.poll() is None:
            first.kill()
        first.wait()
    assert_same_shards(prepared / "chess", out / "chess")
    assert comparable(read_manifest(out / "chess")) == comparable(read_manifest(prepared / "chess"))
    assert sorted(p.name for p in (out / "chess").iterdir() if p.name.startswith(".")) == []


def test_second_scene_locked_fails_before_any_work(folder_root, tmp_path):
    with folder_lock(tmp_path / "out" / "chess"):
        with pytest.raises(FolderBusyError, match=f"pid {os.getpid()} on"):
            prepare(folder_root, tmp_path / "out", **OPTS)
        assert [p.name for p in (tmp_path / "out" / "chess").iterdir()] == [LOCK_NAME]


# -- stale temporary files ----------------------------------------------------------------


def test_stale_temps_of_dead_runs_removed_live_ones_kept(folder_root, tmp_path):
    scene = tmp_path / "out" / "chess"
    scene.mkdir(parents=True)
    dead = dead_pid()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        stale = [scene / f".train-00000.h5.tmp-{dead}.h5", scene / f".manifest.json.tmp-{dead}"]
        running = scene / f".train-00001.h5.tmp-{live.pid}.h5"
        for p in [*stale, running]:
            p.write_bytes(b"\0" * 1000)
        prepare(folder_root, tmp_path / "out", **OPTS)
        assert not any(p.exists() for p in stale)
        assert running.read_bytes() == b"\0" * 1000  # another process's: never deleted
    finally:
        live.kill()
        live.wait()
    prepare(folder_root, tmp_path / "out", **OPTS)  # its owner gone, the next run removes it
    assert temps(scene) == []


# -- full disk ----------------------------------------------------------------------------


def _budget(monkeypatch, nbytes: int) -> None:
    """Make shard writes fail with ENOSPC once ``nbytes`` went to disk."""
    left = [nbytes]

    def pwrite(fd, data, offset):
        n = len(data)
        if n > left[0]:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        left[0] -= n
        return os.pwrite(fd, data, offset)

    monkeypatch.setattr(G, "_pwrite", pwrite)


def test_full_disk_patched_clear_error_exit_1(folder_root, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    prepare(folder_root, out, **OPTS)
    before = digests(out / "chess")
    _budget(monkeypatch, 1_000_000)  # one shard without depth (~0.8 MB) fits, two do not
    args = ["prepare", "--root", str(folder_root), "--out", str(out), "--workers", "0",
            "--frames-per-shard", "3", "--no-progress"]  # fmt: skip
    assert main(args) == 1
    err = capsys.readouterr().err
    assert err.startswith(
        f"hgloc prepare: error: no space left on device: {out / 'chess' / 'train-00001.h5'}"
    )
    after = digests(out / "chess")
    assert after["train-00001.h5"] == before["train-00001.h5"]  # the old complete file
    assert after["train-00002.h5"] == before["train-00002.h5"]
    assert after["train-00000.h5"] != before["train-00000.h5"]  # rewritten before the error
    assert "manifest.json" not in after  # the scene is incomplete, as documented
    assert not any(n.startswith(".") for n in after)  # no temp file, no lock
    with h5py.File(out / "chess" / "train-00001.h5") as f:
        assert f["images"].shape[0] == 3 and "depth" in f
    monkeypatch.undo()
    assert main(args) == 0
    with h5py.File(out / "chess" / "train-00001.h5") as f:
        assert "depth" not in f


def test_full_disk_patched_library_error(folder_root, tmp_path, monkeypatch):
    _budget(monkeypatch, 10_000)
    with pytest.raises(DiskFullError, match=r"^no space left on device: .*train-00000\.h5 "):
        prepare(folder_root, tmp_path / "out", **{**OPTS, "workers": 2})
    assert list((tmp_path / "out" / "chess").iterdir()) == []


@pytest.mark.parametrize("budget", [0, 600, 2_000, 9_000, 30_000])
def test_guarded_file_stays_consistent_after_a_failed_write(tmp_path, monkeypatch, budget):
    """What HDF5 sees through the guard after ENOSPC is a valid file (memory over disk)."""
    _budget(monkeypatch, budget)
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, size=(6, 40, 50, 3), dtype=np.uint8)
    path = tmp_path / "x.h5"
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC)
    guard = G.GuardedFile(fd)
    with h5py.File(guard, "w") as f:  # written to the end, as if nobody checked
        d = f.create_dataset("images", (8, 40, 50, 3), np.uint8, chunks=(1, 40, 50, 3),
                             maxshape=(None, 40, 50, 3))  # fmt: skip
        for i, img in enumerate(images):
            d[i] = img
        d.resize(6, axis=0)
        f.attrs["fingerprint"] = "x" * 64
    assert guard.error is not None and guard.error.errno == errno.ENOSPC
    guard.seek(0)
    image = guard.read()
    os.close(fd)
    with h5py.File(io.BytesIO(image), "r") as f:
        np.testing.assert_array_equal(f["images"][()], images)
        assert f.attrs["fingerprint"] == "x" * 64


@pytest.fixture
def small_fs(tmpfs):
    """A 3 MB tmpfs (skipped where mounting is not permitted)."""
    return tmpfs(3)


def test_full_disk_tmpfs_no_crash(folder_root, small_fs):
    out = small_fs / "out"
    first = cli(folder_root, out, "--image-size", "32")
    assert first.returncode == 0, first.stderr
    before = digests(out / "chess")
    proc = cli(folder_root, out, "--image-size", "256")  # ~4.4 MB of shards on 3 MB
    assert proc.returncode == 1, proc.stderr[-3000:]  # not a segfault (139)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr[-3000:]  # one message, no HDF5 traceback
    assert lines[0].startswith(f"hgloc prepare: error: no space left on device: {out / 'chess'}/")
    after = digests(out / "chess")
    assert not any(n.startswith(".") for n in after)
    failed = lines[0].split(": ")[3].split()[0]
    assert Path(failed).name in before and after[Path(failed).name] == before[Path(failed).name]
    for name, digest in after.items():  # every file is a complete shard, old or new
        with h5py.File(out / "chess" / name) as f:
            assert f.attrs["fingerprint"] and f["images"].shape[0] >= 1, (name, digest)


# -- files prepare did not make -----------------------------------------------------------


def _foreign_h5(path: Path) -> None:
    with h5py.File(path, "w") as f:
        f["data"] = np.arange(3)


FOREIGN = {
    "manifest_markdown": ("manifest.json", lambda p: p.write_text("# my manifest notes\n")),
    "manifest_other_json": ("manifest.json", lambda p: p.write_text(json.dumps({"a": 1}))),
    "shard_text": ("train-00001.h5", lambda p: p.write_text("not hdf5")),
    "shard_other_hdf5": ("test-00000.h5", _foreign_h5),
}


@pytest.mark.parametrize("case", sorted(FOREIGN))
def test_foreign_files_are_never_replaced(case, folder_root, tmp_path):
    name, make = FOREIGN[case]
    scene = tmp_path / "out" / "chess"
    scene.mkdir(parents=True)
    make(scene / name)
    before = digests(scene)
    what = "an hgloc manifest" if name == "manifest.json" else "an hgloc shard"
    with pytest.raises(HglocError) as err:
        prepare(folder_root, tmp_path / "out", **OPTS)
    assert str(err.value) == (
        f"{scene / name}: exists and is not {what}; refusing to replace it "
        "(move it away or choose another path)"
    )
    assert digests(scene) == before  # nothing written before the check


def test_foreign_file_with_a_shard_name_outside_the_plan_is_kept(folder_root, tmp_path):
    scene = tmp_path / "out" / "chess"
    scene.mkdir(parents=True)
    (scene / "train-00009.h5").write_text("mine")
    prepare(folder_root, tmp_path / "out", **OPTS)
    assert (scene / "train-00009.h5").read_text() == "mine"  # not deleted as a stale shard


# -- bad options --------------------------------------------------------------------------


def test_absurd_image_size_rejected_before_any_work(folder_root, tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="image_size must be 8 to 4096 pixels"):
        prepare(folder_root, out, **{**OPTS, "image_size": 100000})
    assert main(["prepare", "--root", str(folder_root), "--out", str(out), "--image-size",
                 "100000", "--no-progress"]) == 2  # fmt: skip
    assert "4096" in capsys.readouterr().err
    assert not out.exists()


def test_upscaling_rejected_when_asked(folder_root, tmp_path):
    with pytest.raises(ValueError) as err:
        prepare(folder_root, tmp_path / "out", **OPTS, allow_upscale=False)  # 256 > 60
    msg = str(err.value)
    assert "larger than the smaller side" in msg and "80x60" in msg and "at most 60" in msg
    assert not (tmp_path / "out").exists()
    prepare(folder_root, tmp_path / "out", **{**OPTS, "image_size": 60}, allow_upscale=False)


def test_out_under_a_regular_file(folder_root, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    out = tmp_path / "file" / "out"
    with pytest.raises(HglocError) as err:
        prepare(folder_root, out, **OPTS)
    assert str(err.value) == (
        f"output folder {out}: cannot be created, {tmp_path / 'file'} is a regular file, "
        "not a folder"
    )
    assert main(["prepare", "--root", str(folder_root), "--out", str(out), "--no-progress"]) == 1
    assert "is a regular file" in capsys.readouterr().err
    assert (tmp_path / "file").read_text() == "x"
