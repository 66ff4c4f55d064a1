"""prepare(): shard contents, statistics, layouts, resumability, bad input; and it fails loudly
and never loses a file: concurrent runs, stale temps, full disk, foreign files."""

from __future__ import annotations

import hashlib
import json
import os
import socket
import subprocess
import sys
import textwrap
import time
import zipfile
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from hgloc.cli.main import main
from hgloc.core.errors import DataError, DiskFullError, FolderBusyError, HglocError
from hgloc.core.locks import LOCK_NAME, folder_lock
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.data.readers.sevenscenes.layout import format_pose, format_split
from hgloc.geometry import pose_to_matrix, project_to_rotation
from tests import helpers
from tests.data.scene_tree import (
    FRAMES,
    SIZE,
    png_bytes,
    random_pose,
    read_manifest,
    write_folder,
    write_zip,
)
from tests.helpers import REPO, dead_pid, temps

N_TRAIN = len(FRAMES[1]) + len(FRAMES[2])


N_TEST = len(FRAMES[3])


OPTS = {"workers": 0, "frames_per_shard": 3, "depth": True, "progress": False}


def read_shards(scene_dir: Path) -> dict:
    """Return ``{file: {dataset: array}}`` of every shard of a prepared scene."""
    out = {}
    for p in sorted(scene_dir.glob("*.h5")):
        with h5py.File(p, "r") as f:
            out[p.name] = {k: f[k][()] for k in f}
    return out


def assert_same_shards(a: Path, b: Path) -> None:
    sa, sb = read_shards(a), read_shards(b)
    assert sa.keys() == sb.keys()
    for name in sa:
        assert sa[name].keys() == sb[name].keys()
        for k in sa[name]:
            np.testing.assert_array_equal(sa[name][k], sb[name][k], err_msg=f"{name}/{k}")


def comparable(m: dict) -> dict:
    """A manifest without what legitimately differs between layouts (source, fingerprints)."""
    m = {k: v for k, v in m.items() if k != "source"}
    for split in m["splits"].values():
        split["shards"] = [
            {k: v for k, v in s.items() if k != "fingerprint"} for s in split["shards"]
        ]
    return m


def mtimes(scene_dir: Path) -> dict:
    return {p.name: p.stat().st_mtime_ns for p in scene_dir.iterdir()}


_CRASH = """
import os, signal, sys
import hgloc.data.prepare.pipeline as P
import hgloc.data.prepare.workers as W
calls = [0]
work = W._work
def dying(*args):
    calls[0] += 1
    if calls[0] == 5:  # mid-way through the second shard, its temp file open
        os.kill(os.getpid(), signal.SIGKILL)
    return work(*args)
W._work = dying
P.prepare(P.PrepareConfig(root=sys.argv[1], out=sys.argv[2], workers=0, frames_per_shard=3,
                          depth=True, progress=False))
"""


BAD = "seq-01/frame-000001"


def _resized_pose(files):
    T = np.eye(4)
    T[:3, :3] *= 2.0
    files[f"{BAD}.pose.txt"] = format_pose(T).encode()


def _nan_pose(files):
    text = files[f"{BAD}.pose.txt"].decode().split()
    text[0] = "nan"
    files[f"{BAD}.pose.txt"] = " ".join(text).encode()


CASES = {
    "missing_color": (lambda f: f.pop(f"{BAD}.color.png"), "color.png", "missing"),
    "truncated_png": (
        lambda f: f.update({f"{BAD}.color.png": f[f"{BAD}.color.png"][:300]}),
        "color.png",
        "decode",
    ),
    "corrupt_png": (
        lambda f: f.update({f"{BAD}.color.png": b"\x89PNG garbage" * 20}),
        "color.png",
        "decode",
    ),
    "missing_pose": (lambda f: f.pop(f"{BAD}.pose.txt"), "pose.txt", "missing"),
    "pose_count": (
        lambda f: f.update({f"{BAD}.pose.txt": b"1 0 0\n0 1 0\n"}),
        "pose.txt",
        "16 values",
    ),
    "pose_nonfinite": (_nan_pose, "pose.txt", "non-finite"),
    "pose_not_rotation": (_resized_pose, "pose.txt", "not a rotation"),
    "size_differs": (
        lambda f: f.update(
            {f"{BAD}.color.png": png_bytes(np.zeros((SIZE[0] + 10, SIZE[1], 3), np.uint8))}
        ),
        "color.png",
        "differs",
    ),
}


def _bad_source(case: str, chess_files, tmp_path: Path) -> tuple[Path, str, str]:
    """The chess tree with ``CASES[case]`` applied to frame 1: ``(root, suffix, problem)``."""
    mutate, suffix, problem = CASES[case]
    files = dict(chess_files[0])
    mutate(files)
    return write_folder(tmp_path / "src", "chess", files).parent, suffix, problem


def _break_seq_zip(root: Path, seq: str = "seq-01") -> None:
    """Rewrite chess.zip with the nested seq archive replaced by garbage."""
    path = root / "chess.zip"
    with zipfile.ZipFile(path) as z:
        members = {i.filename: z.read(i) for i in z.infolist()}
    members[f"chess/{seq}.zip"] = b"PK\x03\x04 this is not a zip" * 10
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)


def test_counts_shapes_and_manifest(prepared):
    m = read_manifest(prepared / "chess")
    assert m["schema_version"] == 2 and m["scene"] == "chess"
    assert m["image_size"] == [256, 341]  # 80x60 -> smaller side 256, aspect kept
    assert m["splits"]["train"]["frames"] == N_TRAIN and m["splits"]["test"]["frames"] == N_TEST
    assert [s["file"] for s in m["splits"]["train"]["shards"]] == [
        f"train-0000{i}.h5" for i in range(3)
    ]
    assert m["skipped"] == [] and m["source"]["layout"] == "folder"
    shards = read_shards(prepared / "chess")
    imgs = shards["train-00000.h5"]["images"]
    assert imgs.shape == (3, 256, 341, 3) and imgs.dtype == np.uint8
    seq = np.concatenate([shards[f"train-0000{i}.h5"]["seq"] for i in range(3)])
    frame = np.concatenate([shards[f"train-0000{i}.h5"]["frame"] for i in range(3)])
    assert list(zip(seq, frame)) == [(s, f) for s in (1, 2) for f in FRAMES[s]]
    with h5py.File(prepared / "chess" / "train-00000.h5") as f:
        assert f["images"].chunks == (1, 256, 341, 3)
        assert f.attrs["scene"] == "chess" and f.attrs["split"] == "train"
        assert f.attrs["schema_version"] == 2 and len(f.attrs["fingerprint"]) == 64


def test_poses_match_source_through_geometry(prepared, chess_files):
    _, poses = chess_files
    for name, data in read_shards(prepared / "chess").items():
        T = pose_to_matrix(
            torch.from_numpy(data["q"]).double(), torch.from_numpy(data["t"]).double()
        )
        for i, (s, f) in enumerate(zip(data["seq"], data["frame"])):
            src = torch.from_numpy(poses[int(s), int(f)])
            np.testing.assert_allclose(T[i, :3, :3], project_to_rotation(src[:3, :3]), atol=1e-6)
            np.testing.assert_allclose(T[i, :3, 3], src[:3, 3], atol=1e-6)
        assert (data["q"][:, 0] >= 0).all(), name


def test_stats_equal_direct_numpy_over_train(prepared):
    shards = read_shards(prepared / "chess")
    imgs = np.concatenate([v["images"] for k, v in shards.items() if k.startswith("train")])
    x = imgs.reshape(-1, 3).astype(np.float64) / 255
    m = read_manifest(prepared / "chess")
    np.testing.assert_allclose(m["mean"], x.mean(0), rtol=1e-10)
    np.testing.assert_allclose(m["std"], x.std(0), rtol=1e-10)


def test_depth_registered_invalid_zero(prepared, chess_files):
    # Registered to the colour camera (tests/data/prepare/test_depth.py checks the geometry):
    # the source's 500..3999 mm move by the depth -> RGB offset (< 1% + 3 mm), 65535 is 0.
    d = read_shards(prepared / "chess")["test-00000.h5"]["depth"]
    assert d.dtype == np.uint16 and d.shape == (3, 256, 341)
    assert (d != 65535).all() and (d == 0).any()
    assert set(np.unique(d)) - {0} <= set(range(490, 4050))


def test_zip_layout_gives_identical_shards(prepared, zip_root, tmp_path):
    prepare(PrepareConfig(root=zip_root, out=tmp_path / "out", **OPTS))
    assert_same_shards(prepared / "chess", tmp_path / "out" / "chess")
    mz = read_manifest(tmp_path / "out" / "chess")
    assert mz["source"]["layout"] == "zip"
    assert comparable(mz) == comparable(read_manifest(prepared / "chess"))


def test_workers_two_matches_in_process(prepared, zip_root, tmp_path):
    prepare(PrepareConfig(root=zip_root, out=tmp_path / "out", **{**OPTS, "workers": 2}))
    assert_same_shards(prepared / "chess", tmp_path / "out" / "chess")


def test_unchanged_rerun_rewrites_nothing_and_change_rewrites_one_shard(folder_root, tmp_path):
    out = tmp_path / "out"
    prepare(PrepareConfig(root=folder_root, out=out, **OPTS))
    before = mtimes(out / "chess")
    prepare(PrepareConfig(root=folder_root, out=out, **OPTS))
    assert mtimes(out / "chess") == before
    pose = folder_root / "chess" / "seq-03" / "frame-000001.pose.txt"
    pose.write_text(format_pose(random_pose(np.random.default_rng(5))))
    prepare(PrepareConfig(root=folder_root, out=out, **OPTS))
    after = mtimes(out / "chess")
    changed = {k for k in after if after[k] != before.get(k)}
    assert changed == {"test-00000.h5", "manifest.json"}


def test_changed_options_rebuild_and_stale_shards_removed(folder_root, tmp_path):
    out = tmp_path / "out"
    prepare(PrepareConfig(root=folder_root, out=out, **OPTS))
    prepare(
        PrepareConfig(
            root=folder_root, out=out, **{**OPTS, "frames_per_shard": 100, "compression": "lzf"}
        )
    )
    names = sorted(p.name for p in (out / "chess").iterdir())
    assert names == ["manifest.json", "test-00000.h5", "train-00000.h5"]
    with h5py.File(out / "chess" / "train-00000.h5") as f:
        assert f["images"].compression == "lzf" and f["images"].shape[0] == N_TRAIN


def test_resume_after_kill_equals_clean_run(folder_root, tmp_path, prepared):
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(_CRASH), str(folder_root), str(out)], env=env
    )
    assert proc.returncode == -9
    left = sorted(p.name for p in (out / "chess").iterdir())
    assert "manifest.json" not in left and "train-00000.h5" in left
    assert any(".tmp-" in n for n in left)  # the half-written shard
    first = (out / "chess" / "train-00000.h5").stat().st_mtime_ns
    prepare(PrepareConfig(root=folder_root, out=out, **OPTS))
    assert (out / "chess" / "train-00000.h5").stat().st_mtime_ns == first  # reused
    assert not any(".tmp-" in p.name for p in (out / "chess").iterdir())
    assert_same_shards(prepared / "chess", out / "chess")
    assert comparable(read_manifest(out / "chess")) == comparable(read_manifest(prepared / "chess"))


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_frame_fails_naming_file(case, chess_files, tmp_path):
    root, suffix, problem = _bad_source(case, chess_files, tmp_path)
    with pytest.raises(DataError) as err:
        prepare(PrepareConfig(root=root, out=tmp_path / "out", **OPTS))
    msg = str(err.value)
    assert f"frame-000001.{suffix}" in msg and "chess" in msg and problem in msg
    assert not (tmp_path / "out" / "chess" / "manifest.json").exists()


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_frame_skipped_and_listed(case, chess_files, tmp_path):
    root, suffix, problem = _bad_source(case, chess_files, tmp_path)
    prepare(PrepareConfig(root=root, out=tmp_path / "out", **{**OPTS, "on_error": "skip"}))
    m = read_manifest(tmp_path / "out" / "chess")
    assert m["splits"]["train"]["frames"] == N_TRAIN - 1
    [entry] = m["skipped"]
    assert (entry["split"], entry["seq"], entry["frame"]) == ("train", 1, 1)
    assert entry["file"].endswith(f"frame-000001.{suffix}") and problem in entry["reason"]
    # a later run with on_error=fail does not accept the skipping shard silently
    with pytest.raises(DataError, match=f"frame-000001.{suffix}"):
        prepare(PrepareConfig(root=root, out=tmp_path / "out", **OPTS))
    assert not (tmp_path / "out" / "chess" / "manifest.json").exists()


def test_bad_input_after_good_run_removes_manifest(folder_root, tmp_path):
    prepare(PrepareConfig(root=folder_root, out=tmp_path / "out", **OPTS))
    (folder_root / "chess" / "seq-03" / "frame-000002.color.png").write_bytes(b"broken")
    with pytest.raises(DataError, match="frame-000002.color.png"):
        prepare(PrepareConfig(root=folder_root, out=tmp_path / "out", **OPTS))
    assert not (tmp_path / "out" / "chess" / "manifest.json").exists()


def test_missing_split_file_fails_even_when_skipping(chess_files, tmp_path):
    files = {k: v for k, v in chess_files[0].items() if k != "TrainSplit.txt"}
    root = write_folder(tmp_path / "src", "chess", files).parent
    for on_error in ("fail", "skip"):
        with pytest.raises(DataError, match="TrainSplit.txt"):
            prepare(
                PrepareConfig(root=root, out=tmp_path / "out", **{**OPTS, "on_error": on_error})
            )


def test_broken_sequence_zip(zip_root, tmp_path):
    _break_seq_zip(zip_root)
    with pytest.raises(DataError, match="seq-01.zip"):
        prepare(PrepareConfig(root=zip_root, out=tmp_path / "out", **OPTS))
    prepare(PrepareConfig(root=zip_root, out=tmp_path / "out", **{**OPTS, "on_error": "skip"}))
    m = read_manifest(tmp_path / "out" / "chess")
    assert m["splits"]["train"]["frames"] == len(FRAMES[2])
    [entry] = m["skipped"]
    assert entry["seq"] == 1 and entry["frame"] is None and "seq-01.zip" in entry["reason"]


def test_broken_outer_zip(tmp_path):
    (tmp_path / "chess.zip").write_bytes(b"not a zip at all")
    with pytest.raises(DataError, match="chess.zip"):
        prepare(PrepareConfig(root=tmp_path, out=tmp_path / "out", **OPTS))


def test_corrupt_member_in_zip(tmp_path, chess_files):
    files = chess_files[0]
    write_zip(tmp_path, "chess", files, deflate_seqs=())
    path = tmp_path / "chess.zip"
    raw = bytearray(path.read_bytes())
    target = files[f"{BAD}.color.png"]
    pos = raw.find(target[100:140])  # inside the stored PNG of the stored seq-01.zip
    assert pos > 0
    raw[pos : pos + 8] = b"\x00" * 8
    path.write_bytes(bytes(raw))
    with pytest.raises(DataError, match="frame-000001.color.png"):
        prepare(PrepareConfig(root=tmp_path, out=tmp_path / "out", **OPTS))


def test_unknown_scene_and_empty_root(folder_root, tmp_path):
    with pytest.raises(DataError, match="kitchen"):
        prepare(PrepareConfig(root=folder_root, out=tmp_path / "out", scenes=["kitchen"], **OPTS))
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no dataset recognised in .*empty: expected 7-Scenes"):
        prepare(PrepareConfig(root=tmp_path / "empty", out=tmp_path / "out", **OPTS))
    with pytest.raises(DataError, match="no 7-Scenes scene"):
        prepare(
            PrepareConfig(root=tmp_path / "empty", out=tmp_path / "out", format="7scenes", **OPTS)
        )


def test_all_scenes_by_default_and_by_name(tmp_path, chess_files):
    write_folder(tmp_path / "src", "chess", chess_files[0])
    files = dict(chess_files[0])
    files["TrainSplit.txt"] = format_split([1]).encode()
    files["TestSplit.txt"] = format_split([2, 3]).encode()
    write_zip(tmp_path / "src", "fire", files)
    out = prepare(PrepareConfig(root=tmp_path / "src", out=tmp_path / "out", **OPTS))
    assert out == [tmp_path / "out" / s / "manifest.json" for s in ("chess", "fire")]
    assert read_manifest(tmp_path / "out" / "fire")["splits"]["test"]["frames"] == 6
    assert prepare(
        PrepareConfig(root=tmp_path / "src", out=tmp_path / "o2", scenes="fire", **OPTS)
    ) == [tmp_path / "o2" / "fire" / "manifest.json"]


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
P.prepare(P.PrepareConfig(root=sys.argv[1], out=sys.argv[2], workers=0, frames_per_shard=3,
                          depth=True, progress=False))
"""


_budget = helpers.disk_budget


@pytest.fixture
def small_fs(tmpfs):
    """A 3 MB tmpfs (skipped where mounting is not permitted)."""
    return tmpfs(3)


def _foreign_h5(path: Path) -> None:
    with h5py.File(path, "w") as f:
        f["data"] = np.arange(3)


FOREIGN = {
    "manifest_markdown": ("manifest.json", lambda p: p.write_text("# my manifest notes\n")),
    "manifest_other_json": ("manifest.json", lambda p: p.write_text(json.dumps({"a": 1}))),
    "shard_text": ("train-00001.h5", lambda p: p.write_text("not hdf5")),
    "shard_other_hdf5": ("test-00000.h5", _foreign_h5),
}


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
            prepare(PrepareConfig(root=folder_root, out=tmp_path / "out", **OPTS))
        assert [p.name for p in (tmp_path / "out" / "chess").iterdir()] == [LOCK_NAME]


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
        prepare(PrepareConfig(root=folder_root, out=tmp_path / "out", **OPTS))
        assert not any(p.exists() for p in stale)
        assert running.read_bytes() == b"\0" * 1000  # another process's: never deleted
    finally:
        live.kill()
        live.wait()
    prepare(
        PrepareConfig(root=folder_root, out=tmp_path / "out", **OPTS)
    )  # its owner gone, the next run removes it
    assert temps(scene) == []


def test_full_disk_patched_clear_error_exit_1(folder_root, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    prepare(PrepareConfig(root=folder_root, out=out, **OPTS))
    before = digests(out / "chess")
    _budget(monkeypatch, 1_000_000)  # one shard without depth (~0.8 MB) fits, two do not
    args = [
        "prepare",
        "--root",
        str(folder_root),
        "--out",
        str(out),
        "--workers",
        "0",
        "--frames-per-shard",
        "3",
        "--no-progress",
    ]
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
        prepare(PrepareConfig(root=folder_root, out=tmp_path / "out", **{**OPTS, "workers": 2}))
    assert list((tmp_path / "out" / "chess").iterdir()) == []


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


@pytest.mark.parametrize("case", sorted(FOREIGN))
def test_foreign_files_are_never_replaced(case, folder_root, tmp_path):
    name, make = FOREIGN[case]
    scene = tmp_path / "out" / "chess"
    scene.mkdir(parents=True)
    make(scene / name)
    before = digests(scene)
    what = "an hgloc manifest" if name == "manifest.json" else "an hgloc shard"
    with pytest.raises(HglocError) as err:
        prepare(PrepareConfig(root=folder_root, out=tmp_path / "out", **OPTS))
    assert str(err.value) == (
        f"{scene / name}: exists and is not {what}; refusing to replace it "
        "(move it away or choose another path)"
    )
    assert digests(scene) == before  # nothing written before the check


def test_foreign_file_with_a_shard_name_outside_the_plan_is_kept(folder_root, tmp_path):
    scene = tmp_path / "out" / "chess"
    scene.mkdir(parents=True)
    (scene / "train-00009.h5").write_text("mine")
    prepare(PrepareConfig(root=folder_root, out=tmp_path / "out", **OPTS))
    assert (scene / "train-00009.h5").read_text() == "mine"  # not deleted as a stale shard


def test_absurd_image_size_rejected_before_any_work(folder_root, tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="image_size must be 8 to 4096 pixels"):
        prepare(PrepareConfig(root=folder_root, out=out, **{**OPTS, "image_size": 100000}))
    assert (
        main(
            [
                "prepare",
                "--root",
                str(folder_root),
                "--out",
                str(out),
                "--image-size",
                "100000",
                "--no-progress",
            ]
        )
        == 2
    )
    assert "4096" in capsys.readouterr().err
    assert not out.exists()


def test_upscaling_rejected_when_asked(folder_root, tmp_path):
    with pytest.raises(ValueError) as err:
        prepare(
            PrepareConfig(root=folder_root, out=tmp_path / "out", **OPTS, allow_upscale=False)
        )  # 256 > 60
    msg = str(err.value)
    assert "larger than the smaller side" in msg and "80x60" in msg and "at most 60" in msg
    assert not (tmp_path / "out").exists()
    prepare(
        PrepareConfig(
            root=folder_root,
            out=tmp_path / "out",
            **{**OPTS, "image_size": 60},
            allow_upscale=False,
        )
    )


def test_out_under_a_regular_file(folder_root, tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    out = tmp_path / "file" / "out"
    with pytest.raises(HglocError) as err:
        prepare(PrepareConfig(root=folder_root, out=out, **OPTS))
    assert str(err.value) == (
        f"output folder {out}: cannot be created, {tmp_path / 'file'} is a regular file, "
        "not a folder"
    )
    assert main(["prepare", "--root", str(folder_root), "--out", str(out), "--no-progress"]) == 1
    assert "is a regular file" in capsys.readouterr().err
    assert (tmp_path / "file").read_text() == "x"
