"""The prepared-scene schema: manifests (load, list, write) and shards (write, check, summary)."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from hgloc.core.errors import DataError
from hgloc.data.prepare.schema import (
    MANIFEST_NAME,
    SCHEMA_VERSION,
    SHARD_RE,
    ShardMeta,
    ShardWriter,
    check_shard,
    is_manifest,
    is_shard,
    list_prepared_scenes,
    load_manifest,
    open_shard,
    read_shard_summary,
    shard_name,
    shard_poses,
    write_manifest,
)

KEYS = ("schema_version", "scene", "image_size", "mean", "std", "splits", "skipped", "source")


def manifest(**kw) -> dict:
    return {
        **{k: None for k in KEYS},
        "schema_version": SCHEMA_VERSION,
        "scene": "s",
        "splits": {},
        "image_size": [4, 6],
        "mean": [0.5] * 3,
        "std": [0.2] * 3,
        **kw,
    }


def test_shard_names():
    assert shard_name("train", 3) == "train-00003.h5"
    assert SHARD_RE.match("test-00012.h5") and not SHARD_RE.match("val-00000.h5")
    assert not SHARD_RE.match("train-1.h5")


def test_load_manifest(tmp_path):
    (tmp_path / "s").mkdir()
    write_manifest(tmp_path / "s" / MANIFEST_NAME, manifest(extra=1))
    assert load_manifest(tmp_path, "s")["extra"] == 1


def test_missing_manifest_lists_the_prepared_scenes(tmp_path):
    for name in ("b", "a"):
        (tmp_path / name).mkdir()
        (tmp_path / name / MANIFEST_NAME).write_text("{}")
    with pytest.raises(
        DataError,
        match=rf"^no manifest {tmp_path}/x/manifest.json: scene 'x' is "
        r"not prepared .*Prepared scenes in .*: a, b$",
    ):
        load_manifest(tmp_path, "x")
    with pytest.raises(DataError, match=r"Prepared scenes in .*nope: none$"):
        load_manifest(tmp_path / "nope", "x")


@pytest.mark.parametrize(
    ("text", "msg"),
    [
        ("{", r"unreadable manifest"),
        ("[1]", r"not an hgloc manifest \(a JSON object expected\)"),
        (json.dumps(manifest(schema_version=999)), "schema_version 999, this hgloc reads"),
        (
            json.dumps({"schema_version": SCHEMA_VERSION, "scene": "s"}),
            "manifest lacks key\\(s\\) image_size, mean, std, splits, skipped, source$",
        ),
    ],
)
def test_bad_manifests_name_the_file(tmp_path, text, msg):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / MANIFEST_NAME).write_text(text)
    with pytest.raises(DataError, match=rf"^{tmp_path}/s/manifest.json: {msg}"):
        load_manifest(tmp_path, "s")


def test_list_prepared_scenes(tmp_path):
    assert list_prepared_scenes(tmp_path / "nope") == []
    for name in ("z", "a"):
        (tmp_path / name).mkdir()
        (tmp_path / name / MANIFEST_NAME).write_text("{}")
    (tmp_path / "other").mkdir()
    assert list_prepared_scenes(tmp_path) == ["a", "z"]


def test_is_manifest(tmp_path):
    p = tmp_path / "m.json"
    assert not is_manifest(p)
    p.write_text(json.dumps({"schema_version": 1, "scene": "s", "splits": {}}))
    assert is_manifest(p)
    p.write_text(json.dumps({"scene": "s"}))
    assert not is_manifest(p)
    p.write_bytes(b"\xff\xfe")
    assert not is_manifest(p)


def test_write_manifest_only_when_it_changes(tmp_path):
    p = tmp_path / MANIFEST_NAME
    write_manifest(p, manifest())
    assert p.read_text() == json.dumps(manifest(), indent=2) + "\n"
    before = p.stat().st_mtime_ns, p.stat().st_ino
    write_manifest(p, manifest())
    assert (p.stat().st_mtime_ns, p.stat().st_ino) == before
    write_manifest(p, manifest(scene="t"))
    assert json.loads(p.read_text())["scene"] == "t"


def test_write_manifest_refuses_a_foreign_file(tmp_path):
    p = tmp_path / MANIFEST_NAME
    p.write_text("my notes")
    with pytest.raises(Exception, match="exists and is not an hgloc manifest"):
        write_manifest(p, manifest())
    assert p.read_text() == "my notes"


def frame(value, h=4, w=6, depth=False):
    img = np.full((h, w, 3), value, np.uint8)
    res = {
        "image": img,
        "q": np.array([1, 0, 0, 0], np.float32),
        "t": np.array([value, 0, 0], np.float32),
        "sum": np.full(3, value * h * w, np.int64),
        "sumsq": np.full(3, value**2 * h * w, np.int64),
    }
    if depth:
        res["depth"] = np.full((h, w), 1000 + value, np.uint16)
    return res


def write_shard(path, n=2, capacity=3, depth=False, fingerprint="fp"):
    with h5py.File(path, "w") as f:
        w = ShardWriter(f, capacity, ShardMeta("s", "train", 0, fingerprint), depth=depth)
        for i in range(n):
            w.add(frame(i + 1, depth=depth), seq=1, frame=10 + i)
        w.skip({"split": "train", "seq": 1, "frame": 99, "file": "x", "reason": "bad"})
        return w.finish((4, 6), (8, 12) if n else None)


def test_shard_writer_round_trip(tmp_path):
    path = tmp_path / "train-00000.h5"
    summary = write_shard(path, depth=True)
    assert summary == {
        "file": "train-00000.h5",
        "frames": 2,
        "fingerprint": "fp",
        "image_size": [4, 6],
        "source_size": [8, 12],
        "sum": [72, 72, 72],
        "sumsq": [120, 120, 120],
        "count": 48,
        "skipped": [{"split": "train", "seq": 1, "frame": 99, "file": "x", "reason": "bad"}],
    }
    assert is_shard(path)
    with open_shard(path) as f:
        assert check_shard(f, expected_frames=2) == 2
        assert f["frame"][()].tolist() == [10, 11] and f["seq"].dtype == np.int32
        assert f["depth"][()][:, 0, 0].tolist() == [1001, 1002]
        assert f.attrs["scene"] == "s" and f.attrs["schema_version"] == SCHEMA_VERSION
    q, t = shard_poses(path)
    assert q.shape == (2, 4) and t[:, 0].tolist() == [1.0, 2.0]
    assert read_shard_summary(path, "fp") == summary
    assert read_shard_summary(path, "other") is None
    assert read_shard_summary(tmp_path / "none.h5", "fp") is None


def test_empty_shard(tmp_path):
    path = tmp_path / "test-00000.h5"
    summary = write_shard(path, n=0)
    assert summary["frames"] == 0 and summary["source_size"] == [0, 0] and summary["count"] == 0
    with open_shard(path) as f:
        assert check_shard(f) == 0


def test_check_shard_errors(tmp_path):
    path = tmp_path / "x.h5"
    with h5py.File(path, "w") as f:
        f["images"] = np.zeros((1, 2, 2, 3), np.uint8)
    with (
        open_shard(path) as f,
        pytest.raises(
            DataError,
            match=r"x.h5: not an hgloc shard \(no "
            "schema_version attribute\\)$",
        ),
    ):
        check_shard(f)
    write_shard(path)
    with h5py.File(path, "a") as f:
        del f["seq"]
    with (
        open_shard(path) as f,
        pytest.raises(DataError, match=r"x.h5: shard lacks the dataset 'seq'$"),
    ):
        check_shard(f)
    write_shard(path)
    with (
        open_shard(path) as f,
        pytest.raises(
            DataError,
            match=r"x.h5: holds 2 frames, the "
            "manifest says 5: re-run `hgloc prepare`$",
        ),
    ):
        check_shard(f, expected_frames=5)
    with h5py.File(path, "a") as f:
        del f["q"]
        f["q"] = np.zeros((2, 4), np.float64)
    with (
        open_shard(path) as f,
        pytest.raises(
            DataError,
            match=r"dataset 'q' has dtype float64, "
            "expected float32$",
        ),
    ):
        check_shard(f)


def test_open_shard_errors(tmp_path):
    with pytest.raises(
        DataError,
        match=r"^missing shard .*none.h5: rebuild it with `hgloc "
        "prepare`$",
    ):
        open_shard(tmp_path / "none.h5")
    (tmp_path / "bad.h5").write_text("text")
    with pytest.raises(DataError, match=r"bad.h5: not a readable HDF5 shard"):
        open_shard(tmp_path / "bad.h5")
    assert not is_shard(tmp_path / "bad.h5") and not is_shard(tmp_path)


@pytest.mark.parametrize("keep", [3000, 0.5])
def test_a_truncated_shard_is_damaged_with_the_command_that_rebuilds_it(tmp_path, keep):
    path = tmp_path / "train-00000.h5"
    write_shard(path, n=3)
    data = path.read_bytes()
    path.write_bytes(data[: keep if isinstance(keep, int) else int(len(data) * keep)])
    with pytest.raises(DataError) as err:
        open_shard(path, "`hgloc prepare --root R --out O`")
    msg = str(err.value)
    assert msg.startswith(f"{path}: damaged shard (cut short") and "not an hgloc" not in msg
    assert msg.endswith("remove it and rebuild it with `hgloc prepare --root R --out O`")
