"""prepare(): shard contents, statistics, layouts, resumability, skipping and bad input."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from scene_tree import (
    FRAMES,
    SIZE,
    png_bytes,
    random_pose,
    read_manifest,
    write_folder,
    write_zip,
)

from hgloc.data.prepare.pipeline import prepare
from hgloc.data.readers.sevenscenes.layout import format_pose, format_split
from hgloc.errors import DataError
from hgloc.geometry import pose_to_matrix, project_to_rotation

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


def test_counts_shapes_and_manifest(prepared):
    m = read_manifest(prepared / "chess")
    assert m["schema_version"] == 1 and m["scene"] == "chess"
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
        assert f.attrs["schema_version"] == 1 and len(f.attrs["fingerprint"]) == 64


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


def test_depth_rescaled_nearest_invalid_zero(prepared, chess_files):
    d = read_shards(prepared / "chess")["test-00000.h5"]["depth"]
    assert d.dtype == np.uint16 and d.shape == (3, 256, 341)
    assert (d != 65535).all() and (d == 0).any()
    assert set(np.unique(d)) - {0} <= set(range(500, 4000))


def test_zip_layout_gives_identical_shards(prepared, zip_root, tmp_path):
    prepare(zip_root, tmp_path / "out", **OPTS)
    assert_same_shards(prepared / "chess", tmp_path / "out" / "chess")
    mz = read_manifest(tmp_path / "out" / "chess")
    assert mz["source"]["layout"] == "zip"
    assert comparable(mz) == comparable(read_manifest(prepared / "chess"))


def test_workers_two_matches_in_process(prepared, zip_root, tmp_path):
    prepare(zip_root, tmp_path / "out", **{**OPTS, "workers": 2})
    assert_same_shards(prepared / "chess", tmp_path / "out" / "chess")


def test_unchanged_rerun_rewrites_nothing_and_change_rewrites_one_shard(folder_root, tmp_path):
    out = tmp_path / "out"
    prepare(folder_root, out, **OPTS)
    before = mtimes(out / "chess")
    prepare(folder_root, out, **OPTS)
    assert mtimes(out / "chess") == before
    pose = folder_root / "chess" / "seq-03" / "frame-000001.pose.txt"
    pose.write_text(format_pose(random_pose(np.random.default_rng(5))))
    prepare(folder_root, out, **OPTS)
    after = mtimes(out / "chess")
    changed = {k for k in after if after[k] != before.get(k)}
    assert changed == {"test-00000.h5", "manifest.json"}


def test_changed_options_rebuild_and_stale_shards_removed(folder_root, tmp_path):
    out = tmp_path / "out"
    prepare(folder_root, out, **OPTS)
    prepare(folder_root, out, **{**OPTS, "frames_per_shard": 100, "compression": "lzf"})
    names = sorted(p.name for p in (out / "chess").iterdir())
    assert names == ["manifest.json", "test-00000.h5", "train-00000.h5"]
    with h5py.File(out / "chess" / "train-00000.h5") as f:
        assert f["images"].compression == "lzf" and f["images"].shape[0] == N_TRAIN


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
P.prepare(sys.argv[1], sys.argv[2], workers=0, frames_per_shard=3, depth=True, progress=False)
"""


def test_resume_after_kill_equals_clean_run(folder_root, tmp_path, prepared):
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(_CRASH), str(folder_root), str(out)], env=env
    )
    assert proc.returncode == -9
    left = sorted(p.name for p in (out / "chess").iterdir())
    assert "manifest.json" not in left and "train-00000.h5" in left
    assert any(".tmp-" in n for n in left)  # the half-written shard
    first = (out / "chess" / "train-00000.h5").stat().st_mtime_ns
    prepare(folder_root, out, **OPTS)
    assert (out / "chess" / "train-00000.h5").stat().st_mtime_ns == first  # reused
    assert not any(".tmp-" in p.name for p in (out / "chess").iterdir())
    assert_same_shards(prepared / "chess", out / "chess")
    assert comparable(read_manifest(out / "chess")) == comparable(read_manifest(prepared / "chess"))


# -- bad input ----------------------------------------------------------------------------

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


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_frame_fails_naming_file(case, chess_files, tmp_path):
    root, suffix, problem = _bad_source(case, chess_files, tmp_path)
    with pytest.raises(DataError) as err:
        prepare(root, tmp_path / "out", **OPTS)
    msg = str(err.value)
    assert f"frame-000001.{suffix}" in msg and "chess" in msg and problem in msg
    assert not (tmp_path / "out" / "chess" / "manifest.json").exists()


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_frame_skipped_and_listed(case, chess_files, tmp_path):
    root, suffix, problem = _bad_source(case, chess_files, tmp_path)
    prepare(root, tmp_path / "out", **{**OPTS, "on_error": "skip"})
    m = read_manifest(tmp_path / "out" / "chess")
    assert m["splits"]["train"]["frames"] == N_TRAIN - 1
    [entry] = m["skipped"]
    assert (entry["split"], entry["seq"], entry["frame"]) == ("train", 1, 1)
    assert entry["file"].endswith(f"frame-000001.{suffix}") and problem in entry["reason"]
    # a later run with on_error=fail does not accept the skipping shard silently
    with pytest.raises(DataError, match=f"frame-000001.{suffix}"):
        prepare(root, tmp_path / "out", **OPTS)
    assert not (tmp_path / "out" / "chess" / "manifest.json").exists()


def test_bad_input_after_good_run_removes_manifest(folder_root, tmp_path):
    prepare(folder_root, tmp_path / "out", **OPTS)
    (folder_root / "chess" / "seq-03" / "frame-000002.color.png").write_bytes(b"broken")
    with pytest.raises(DataError, match="frame-000002.color.png"):
        prepare(folder_root, tmp_path / "out", **OPTS)
    assert not (tmp_path / "out" / "chess" / "manifest.json").exists()


def test_missing_split_file_fails_even_when_skipping(chess_files, tmp_path):
    files = {k: v for k, v in chess_files[0].items() if k != "TrainSplit.txt"}
    root = write_folder(tmp_path / "src", "chess", files).parent
    for on_error in ("fail", "skip"):
        with pytest.raises(DataError, match="TrainSplit.txt"):
            prepare(root, tmp_path / "out", **{**OPTS, "on_error": on_error})


def _break_seq_zip(root: Path, seq: str = "seq-01") -> None:
    """Rewrite chess.zip with the nested seq archive replaced by garbage."""
    path = root / "chess.zip"
    with zipfile.ZipFile(path) as z:
        members = {i.filename: z.read(i) for i in z.infolist()}
    members[f"chess/{seq}.zip"] = b"PK\x03\x04 this is not a zip" * 10
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)


def test_broken_sequence_zip(zip_root, tmp_path):
    _break_seq_zip(zip_root)
    with pytest.raises(DataError, match="seq-01.zip"):
        prepare(zip_root, tmp_path / "out", **OPTS)
    prepare(zip_root, tmp_path / "out", **{**OPTS, "on_error": "skip"})
    m = read_manifest(tmp_path / "out" / "chess")
    assert m["splits"]["train"]["frames"] == len(FRAMES[2])
    [entry] = m["skipped"]
    assert entry["seq"] == 1 and entry["frame"] is None and "seq-01.zip" in entry["reason"]


def test_broken_outer_zip(tmp_path):
    (tmp_path / "chess.zip").write_bytes(b"not a zip at all")
    with pytest.raises(DataError, match="chess.zip"):
        prepare(tmp_path, tmp_path / "out", **OPTS)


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
        prepare(tmp_path, tmp_path / "out", **OPTS)


def test_unknown_scene_and_empty_root(folder_root, tmp_path):
    with pytest.raises(DataError, match="kitchen"):
        prepare(folder_root, tmp_path / "out", scenes=["kitchen"], **OPTS)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no dataset recognised in .*empty: expected 7-Scenes"):
        prepare(tmp_path / "empty", tmp_path / "out", **OPTS)
    with pytest.raises(DataError, match="no 7-Scenes scene"):
        prepare(tmp_path / "empty", tmp_path / "out", format="7scenes", **OPTS)


def test_all_scenes_by_default_and_by_name(tmp_path, chess_files):
    write_folder(tmp_path / "src", "chess", chess_files[0])
    files = dict(chess_files[0])
    files["TrainSplit.txt"] = format_split([1]).encode()
    files["TestSplit.txt"] = format_split([2, 3]).encode()
    write_zip(tmp_path / "src", "fire", files)
    out = prepare(tmp_path / "src", tmp_path / "out", **OPTS)
    assert out == [tmp_path / "out" / s / "manifest.json" for s in ("chess", "fire")]
    assert read_manifest(tmp_path / "out" / "fire")["splits"]["test"]["frames"] == 6
    assert prepare(tmp_path / "src", tmp_path / "o2", scenes="fire", **OPTS) == [
        tmp_path / "o2" / "fire" / "manifest.json"
    ]
