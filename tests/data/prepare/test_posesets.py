"""prepare --pose-source/--pgt: several ground truths beside one set of image shards."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest
import torch

from hgloc.core.errors import DataError
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.data.prepare.posesets import check_pose_sources
from hgloc.data.readers.sevenscenes.layout import COLOR_FROM_DEPTH
from hgloc.data.shards import ShardDataset
from hgloc.geometry import compose_poses, matrix_to_pose
from hgloc.synth import synth_scene
from tests.helpers import write_pgt_files


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    root = tmp_path_factory.mktemp("posesets")
    synth_scene(
        root / "raw",
        scene="room",
        train_seqs=(1,),
        test_seqs=(2,),
        frames=4,
        seed=0,
        image_size=(24, 32),
        progress=False,
    )
    pgt = root / "pgt"
    write_pgt_files(root / "raw" / "room", pgt / "dslam" / "7scenes", rgb=True)
    write_pgt_files(root / "raw" / "room", pgt / "sfm" / "7scenes", shift=(10.0, 0, 0))
    return root / "raw", pgt


def _prepare(root, out, **kw):
    kw.setdefault("image_size", 8)
    return prepare(PrepareConfig(root=root, out=out, workers=0, progress=False, **kw))


def _shard_sets(folder):
    out = {}
    for path in sorted(folder.glob("*.h5")):
        with h5py.File(path) as f:
            out[path.name] = {k: f[k][()] for k in ("q", "t")} | {
                f"{s}/{k}": f[f"poses/{s}/{k}"][()] for s in f.get("poses", {}) for k in "qtf"
            }
    return out


def test_dslam_equals_original_composed_with_color_from_depth(raw, tmp_path):
    root, pgt = raw
    (manifest,) = _prepare(root, tmp_path, pose_source="original,dslam,sfm", pgt=pgt)
    m = json.loads(manifest.read_text())
    assert m["pose_sources"] == ["original", "dslam", "sfm"] and m["schema_version"] == 2
    assert set(m["source"]["pgt"]) == {"dslam", "sfm"}
    depth_from_color = torch.linalg.inv(torch.tensor(COLOR_FROM_DEPTH, dtype=torch.float64))
    dq, dt = matrix_to_pose(depth_from_color)
    for name, d in _shard_sets(tmp_path / "room").items():
        q0, t0 = torch.from_numpy(d["original/q"]).double(), torch.from_numpy(d["original/t"])
        q, t = compose_poses(q0, t0.double(), dq.expand_as(q0), dt.expand(len(q0), 3))
        assert np.allclose(d["dslam/q"], q.numpy(), atol=1e-6), name
        assert np.allclose(d["dslam/t"], t.numpy(), atol=1e-6), name
        assert np.array_equal(d["q"], d["original/q"]) and np.array_equal(d["t"], d["original/t"])
        assert np.allclose(d["sfm/t"], d["original/t"] + [10, 0, 0], atol=1e-5)
        assert np.all(d["dslam/f"] == 525) and np.all(np.isnan(d["original/f"]))
        # The rotation offset is real: about half a degree between the two cameras.
        assert not np.allclose(d["dslam/q"], d["original/q"], atol=1e-3)


def test_first_source_is_the_shards_q_t_and_the_dataset_picks_a_set(raw, tmp_path):
    root, pgt = raw
    _prepare(root, tmp_path, pose_source="sfm,original", pgt=pgt)
    ds = ShardDataset(tmp_path, "room", "train")
    orig = ShardDataset(tmp_path, "room", "train", pose_source="original")
    assert ds.pose_source == "sfm" and orig.pose_source == "original"
    assert torch.allclose(ds.poses()[1], orig.poses()[1] + torch.tensor([10.0, 0, 0]), atol=1e-5)
    assert torch.allclose(ds[0]["t"], orig[0]["t"] + torch.tensor([10.0, 0, 0]), atol=1e-5)
    with pytest.raises(DataError, match=r"no pose set 'dslam' \(has: sfm, original"):
        ShardDataset(tmp_path, "room", "test", pose_source="dslam")


def test_one_source_from_a_flat_folder_and_the_default_is_unchanged(raw, tmp_path):
    root, pgt = raw
    flat = tmp_path / "flat"
    shutil.copytree(pgt / "sfm" / "7scenes", flat)
    _prepare(root, tmp_path / "a", pose_source="sfm", pgt=flat)
    assert json.loads((tmp_path / "a/room/manifest.json").read_text())["pose_sources"] == ["sfm"]
    (plain,) = _prepare(root, tmp_path / "b")
    assert "pose_sources" not in json.loads(plain.read_text())
    for d in _shard_sets(tmp_path / "b" / "room").values():
        assert set(d) == {"q", "t"}  # no poses/ group without --pose-source
    assert ShardDataset(tmp_path / "b", "room", "test").pose_source == "original"


def test_missing_and_extra_frames_are_named_or_skipped(raw, tmp_path):
    root, _ = raw
    pgt = tmp_path / "pgt"
    write_pgt_files(root / "room", pgt, drop=[(1, 2)], extra=[("test", 2, 99)])
    with pytest.raises(
        DataError,
        match=r"scene 'room': .*room_train\.txt: no sfm pose for "
        r"seq-01/frame-000002\.color\.png.*raw/room/seq-01",
    ):
        _prepare(root, tmp_path / "out", pose_source="sfm", pgt=pgt)
    write_pgt_files(root / "room", pgt, extra=[("test", 2, 99)])
    with pytest.raises(
        DataError,
        match=r"room_test\.txt:\d+: seq-02/frame-000099\.color\.png "
        r"is not a frame of the test split of .*raw/room",
    ):
        _prepare(root, tmp_path / "out", pose_source="sfm", pgt=pgt)
    write_pgt_files(root / "room", pgt, drop=[(1, 2)], extra=[("test", 2, 99)])
    (manifest,) = _prepare(
        root, tmp_path / "out", pose_source="original,sfm", pgt=pgt, on_error="skip"
    )
    m = json.loads(manifest.read_text())
    assert [(e["split"], e["seq"], e["frame"]) for e in m["skipped"]] == [
        ("train", 1, 2),
        ("test", 2, 99),
    ]
    assert m["skipped"][1]["file"].endswith("room_test.txt:1")  # lines are written reversed
    assert m["splits"]["train"]["frames"] == 3 and m["splits"]["test"]["frames"] == 4
    seq, frame = ShardDataset(tmp_path / "out", "room", "train", pose_source="sfm").frame_ids()
    assert list(frame) == [0, 1, 3]


@pytest.mark.parametrize(
    ("sources", "pgt", "fmt", "match"),
    [
        (["colmap"], None, "7scenes", "unknown --pose-source colmap"),
        (["sfm", "sfm"], "DIR", "7scenes", "twice"),
        (["sfm"], None, "7scenes", "needs --pgt"),
        (None, "DIR", "7scenes", "only with --pose-source dslam"),
        (["original", "sfm"], "DIR", "cambridge", "7-Scenes only"),
    ],
)
def test_bad_pose_source_options(tmp_path, sources, pgt, fmt, match):
    with pytest.raises(ValueError, match=match):
        check_pose_sources(sources, tmp_path if pgt else None, fmt)
    assert check_pose_sources(None, None, "cambridge") is None
    assert check_pose_sources(["original"], None, "7scenes") is None


def test_pgt_changes_rebuild_the_shards(raw, tmp_path):
    root, _ = raw
    pgt = tmp_path / "pgt"
    write_pgt_files(root / "room", pgt)
    _prepare(root, tmp_path / "out", pose_source="sfm", pgt=pgt)
    write_pgt_files(root / "room", pgt, shift=(0, 0, 1.0))
    _prepare(root, tmp_path / "out", pose_source="sfm", pgt=pgt)
    t = ShardDataset(tmp_path / "out", "room", "test").poses()[1]
    o = ShardDataset(tmp_path / "out", "room", "test", pose_source="sfm").poses()[1]
    assert torch.equal(t, o)
    (manifest,) = _prepare(root, tmp_path / "orig")
    base = ShardDataset(tmp_path / "orig", "room", "test").poses()[1]
    assert torch.allclose(t, base + torch.tensor([0, 0, 1.0]), atol=1e-5)
