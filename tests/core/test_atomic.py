"""hgloc.core.atomic: atomic writes on a full disk, foreign files, output folders, stale temps."""

from __future__ import annotations

import errno
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from hgloc.core.atomic import (
    atomic_write,
    check_output,
    check_target,
    ensure_dir,
    is_disk_full,
    pid_alive,
    remove_stale_temps,
    temp_path,
)
from hgloc.core.errors import DiskFullError, HglocError, WriteError
from tests.helpers import dead_pid, temps


def no_space(code: int = errno.ENOSPC) -> OSError:
    return OSError(code, os.strerror(code))


@pytest.fixture
def sleeper():
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    yield proc
    proc.kill()
    proc.wait()


def _fail_in_write(p: Path, err: BaseException):
    p.write_text("half")
    raise err


def _chained(err: OSError) -> RuntimeError:
    # what torch.save to a file object raises: its own message, the OSError as context
    try:
        raise err
    except OSError:
        try:
            raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 576")
        except RuntimeError as outer:
            return outer


CASES = {
    "enospc": lambda: no_space(),
    "edquot": lambda: no_space(errno.EDQUOT),
    "chained": lambda: _chained(no_space()),
    "message_only": lambda: OSError("Can't write data (error message = 'No space left on device')"),
}


def test_atomic_write_replaces_and_leaves_no_temp(tmp_path):
    path = tmp_path / "a.json"
    assert atomic_write(path, lambda p: p.write_text("one")) == path
    atomic_write(path, lambda p: p.write_text("two"))
    assert path.read_text() == "two" and temps(tmp_path) == []


@pytest.mark.parametrize("case", sorted(CASES))
def test_full_disk_in_write_is_a_clear_error_previous_file_intact(case, tmp_path):
    path = tmp_path / "last.pt"
    path.write_text("previous complete file")
    with pytest.raises(DiskFullError) as err:
        atomic_write(path, lambda p: _fail_in_write(p, CASES[case]()))
    assert str(err.value).startswith(f"no space left on device: {path}")
    assert isinstance(err.value, HglocError)
    assert ("quota" in str(err.value)) == (case == "edquot")
    assert path.read_text() == "previous complete file"
    assert temps(tmp_path) == []


def test_full_disk_in_rename(tmp_path, monkeypatch):
    path = tmp_path / "m.json"
    path.write_text("old")

    def replace(src, dst):
        raise no_space()

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(DiskFullError, match=f"^no space left on device: {path}"):
        atomic_write(path, lambda p: p.write_text("new"))
    assert path.read_text() == "old" and temps(tmp_path) == []


def test_other_errors_pass_through_and_temp_removed(tmp_path):
    path = tmp_path / "x.txt"
    with pytest.raises(ZeroDivisionError):
        atomic_write(path, lambda p: (p.write_text("half"), 1 / 0))
    assert not path.exists() and temps(tmp_path) == []


def test_an_os_error_is_a_write_error_naming_the_file(tmp_path):
    path = tmp_path / "x.txt"
    denied = PermissionError(errno.EACCES, "Permission denied", str(temp_path(path)))
    with pytest.raises(WriteError, match=rf"cannot write {path}: Permission denied \(nothing") as e:
        atomic_write(path, lambda p: _fail_in_write(p, denied))
    assert e.value.errno == errno.EACCES and str(e.value).startswith("cannot write")
    assert not path.exists() and temps(tmp_path) == []
    # Still an OSError (callers that catch one do), and an input the write read is named.
    missing = FileNotFoundError(errno.ENOENT, "No such file or directory", "/in/put.png")
    with pytest.raises(OSError, match=r"x.txt: /in/put.png: No such file or directory"):
        atomic_write(path, lambda p: _fail_in_write(p, missing))


def test_a_pseudo_file_system_is_not_full(monkeypatch, tmp_path):
    # /proc and /sys have no blocks at all: a write failing there is not "no space left".
    blockless = os.statvfs_result((4096, 4096, 0, 0, 0, 0, 0, 0, 0, 255))
    monkeypatch.setattr(os, "statvfs", lambda folder: blockless)
    path = tmp_path / "x.json"
    with pytest.raises(WriteError) as err:
        atomic_write(path, lambda p: _fail_in_write(p, OSError(errno.EINVAL, "Invalid argument")))
    assert not isinstance(err.value, DiskFullError) and "no space" not in str(err.value)


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux's /proc")
def test_writing_into_proc_says_why_and_not_no_space():
    with pytest.raises(WriteError, match=r"cannot write /proc/x.json: "):
        atomic_write(Path("/proc/x.json"), lambda p: p.write_text("{}"))


def test_is_ours_refuses_foreign_file_before_writing(tmp_path):
    path = tmp_path / "notes.md"
    path.write_text("# my notes\n")
    called = []
    with pytest.raises(HglocError) as err:
        atomic_write(
            path, lambda p: called.append(p), is_ours=lambda p: False, what="an hgloc manifest"
        )
    assert str(err.value) == (
        f"{path}: exists and is not an hgloc manifest; refusing to replace it "
        "(move it away or choose another path)"
    )
    assert called == [] and path.read_text() == "# my notes\n"
    atomic_write(path, lambda p: p.write_text("mine"), is_ours=lambda p: True)
    assert path.read_text() == "mine"
    new = tmp_path / "new.json"  # absent: is_ours is not asked
    atomic_write(new, lambda p: p.write_text("{}"), is_ours=lambda p: 1 / 0)
    assert new.read_text() == "{}"


def test_folder_in_the_way_is_refused(tmp_path):
    (tmp_path / "best.pt").mkdir()
    with pytest.raises(HglocError, match="is a folder"):
        atomic_write(tmp_path / "best.pt", lambda p: p.write_text("x"))


def test_is_disk_full():
    assert is_disk_full(no_space()) and is_disk_full(_chained(no_space(errno.EDQUOT)))
    assert not is_disk_full(OSError(errno.EIO, "I/O error")) and not is_disk_full(None)
    assert not is_disk_full(RuntimeError("unexpected pos 576 vs 534"))
    # the words in a path are not the error
    assert not is_disk_full(
        FileNotFoundError(errno.ENOENT, "missing", "/no space left on device/x")
    )


def test_ensure_dir_creates_and_checks(tmp_path):
    assert ensure_dir(tmp_path / "a" / "b") == tmp_path / "a" / "b"
    assert (tmp_path / "a" / "b").is_dir()
    assert ensure_dir(tmp_path / "c" / "d", create=False) == tmp_path / "c" / "d"
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize("create", [True, False])
def test_ensure_dir_under_a_regular_file(tmp_path, create):
    (tmp_path / "file").write_text("x")
    with pytest.raises(HglocError) as err:
        ensure_dir(tmp_path / "file" / "out" / "chess", "output folder", create=create)
    msg = str(err.value)
    assert msg.startswith(f"output folder {tmp_path / 'file' / 'out' / 'chess'}: ")
    assert f"{tmp_path / 'file'} is a regular file" in msg
    with pytest.raises(HglocError, match="exists and is a file"):
        ensure_dir(tmp_path / "file", create=create)


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_ensure_dir_permission_denied(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o500)
    try:
        with pytest.raises(HglocError, match="permission denied"):
            ensure_dir(ro / "out")
    finally:
        ro.chmod(0o700)


def test_ensure_dir_permission_denied_patched(tmp_path, monkeypatch):
    monkeypatch.setattr(os, "access", lambda path, mode: False)  # as a non-root user sees it
    with pytest.raises(HglocError) as err:
        ensure_dir(tmp_path / "out" / "chess")
    assert str(err.value) == (
        f"output folder {tmp_path / 'out' / 'chess'}: cannot be created, permission denied "
        f"in {tmp_path}"
    )
    with pytest.raises(HglocError, match="not writable"):
        ensure_dir(tmp_path, create=False)


def test_ensure_dir_full_disk(tmp_path, monkeypatch):
    def mkdir(self, *a, **k):
        raise no_space()

    monkeypatch.setattr(Path, "mkdir", mkdir)
    with pytest.raises(DiskFullError, match=f"^no space left on device: {tmp_path / 'out'}"):
        ensure_dir(tmp_path / "out")


def test_pid_alive(sleeper):
    assert pid_alive(os.getpid()) and pid_alive(os.getppid()) and pid_alive(sleeper.pid)
    assert not pid_alive(dead_pid())


def test_remove_stale_temps_only_of_dead_processes(tmp_path, sleeper):
    dead = dead_pid()
    names = {
        f".last.pt.tmp-{dead}.pt": True,  # a killed run's: removed
        f".train-00000.h5.tmp-{dead}": True,  # older prepare naming, no suffix
        f".best.pt.tmp-{sleeper.pid}.pt": False,  # a running writer's: kept
        f".last.pt.tmp-{os.getpid()}.pt": False,
        f".notes.txt.tmp-{dead}.txt": False,  # not matching the pattern
        ".lock": False,
        "last.pt": False,
        f"last.pt.tmp-{dead}.pt": False,  # not our naming (no leading dot)
    }
    for name in names:
        (tmp_path / name).write_text("x")
    (tmp_path / f".dir.pt.tmp-{dead}.pt").mkdir()  # folders are never touched
    removed = remove_stale_temps(tmp_path, "*.[ph][t5]")
    assert sorted(p.name for p in removed) == sorted(n for n, gone in names.items() if gone)
    left = {p.name for p in tmp_path.iterdir()}
    assert left == {n for n, gone in names.items() if not gone} | {f".dir.pt.tmp-{dead}.pt"}
    sleeper.kill()
    sleeper.wait()
    remove_stale_temps(tmp_path, "*.pt")
    assert not (tmp_path / f".best.pt.tmp-{sleeper.pid}.pt").exists()
    assert remove_stale_temps(tmp_path / "missing") == []


def test_temp_path_naming(tmp_path):
    assert temp_path(tmp_path / "last.pt").name == f".last.pt.tmp-{os.getpid()}.pt"


def test_atomic_write_refuses_devices_fifos_and_outside_symlinks(tmp_path):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(HglocError, match=f"{fifo}: is a FIFO, not a regular file"):
        atomic_write(fifo, lambda p: p.write_text("x"))
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and temps(tmp_path) == []
    with pytest.raises(HglocError, match="/dev/null: is a device, not a regular file"):
        check_target("/dev/null")
    outside = tmp_path / "outside.txt"
    outside.write_text("theirs")
    (tmp_path / "out").mkdir()
    link = tmp_path / "out" / "link.txt"
    link.symlink_to(outside)
    with pytest.raises(HglocError, match="is a symlink to .*outside its folder"):
        atomic_write(link, lambda p: p.write_text("x"))
    assert link.is_symlink() and outside.read_text() == "theirs"
    inside = tmp_path / "out" / "inside.txt"
    (tmp_path / "out" / "real.txt").write_text("ours")
    inside.symlink_to("real.txt")
    atomic_write(inside, lambda p: p.write_text("new"))  # a link within the folder: replaced
    assert inside.read_text() == "new" and not inside.is_symlink()


def test_check_output_refuses_inputs_and_foreign_files(tmp_path):
    ckpt = tmp_path / "final.pt"
    ckpt.write_bytes(b"weights")
    with pytest.raises(HglocError, match="final.pt: is the checkpoint; refusing to replace"):
        check_output(ckpt, lambda p: True, "poses", inputs=[("the checkpoint", ckpt)])
    with pytest.raises(HglocError, match="exists and is not poses"):
        check_output(ckpt, lambda p: False, "poses")
    check_output(tmp_path / "new.txt", lambda p: False, "poses")  # missing: fine
    assert ckpt.read_bytes() == b"weights"


def test_every_writer_removes_the_stale_temps_of_its_file(tmp_path, sleeper):
    target = tmp_path / "poses.txt"
    stale = tmp_path / f".poses.txt.tmp-{dead_pid()}.txt"
    live = tmp_path / f".poses.txt.tmp-{sleeper.pid}.txt"
    other = tmp_path / f".other.txt.tmp-{dead_pid()}.txt"
    for p in (stale, live, other):
        p.write_text("half")
    atomic_write(target, lambda p: p.write_text("x"))
    assert not stale.exists() and live.exists() and other.exists()


def test_sweep_false_leaves_the_folder_listing_to_the_caller(tmp_path):
    stale = tmp_path / f".a.txt.tmp-{dead_pid()}.txt"
    stale.write_text("half")
    atomic_write(tmp_path / "a.txt", lambda p: p.write_text("x"), sweep=False)
    assert stale.exists() and (tmp_path / "a.txt").read_text() == "x"
