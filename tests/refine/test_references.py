"""Reference sets: built once from the training split, cache reused, rebuilt when stale, subsets."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest
import torch

from hgloc.core.errors import DataError
from hgloc.data.shards import ShardDataset
from hgloc.geometry import pose_to_matrix
from hgloc.refine import ReferenceSet, build
from tests.refine.conftest import KEYPOINTS


@pytest.fixture
def scene_copy(depth_refs, tmp_path):
    """A copy of the scene with the cache depth_refs wrote: ``(data, scene)``."""
    src = depth_refs.cache_path.parent
    shutil.copytree(src, tmp_path / src.name)
    return tmp_path, src.name


def _spy_compute(monkeypatch, depth_refs) -> list:
    """Count feature passes; each gives depth_refs' arrays without computing them again."""
    calls = []

    def compute(ds, extractor, edge, mode):
        calls.append(ds.scene)
        return depth_refs._arrays

    monkeypatch.setattr(build, "_compute", compute)
    return calls


def test_the_training_split_only_with_its_poses_and_camera(depth_refs, depth_scene):
    data, scene, _ = depth_scene
    train = ShardDataset(data, scene, "train", depth=True)
    assert depth_refs.built and depth_refs.cache_path.name == f"features-sift-{KEYPOINTS}.h5"
    assert len(depth_refs) == len(train) == 20
    assert np.array_equal(depth_refs.seq, train.frame_ids()[0])
    q, t = train.poses()
    assert torch.allclose(depth_refs.world_from_label, pose_to_matrix(q.double(), t.double()))
    assert torch.allclose(depth_refs.K, train.camera["K"].double()) and depth_refs.image_size == (
        120,
        160,
    )
    assert (depth_refs.keypoint_counts() > 20).all()  # keypoints with depth, in every frame


def test_the_cache_is_reused_then_rebuilt_when_stale(scene_copy, depth_refs, monkeypatch):
    data, scene = scene_copy
    calls = _spy_compute(monkeypatch, depth_refs)
    again = ReferenceSet.open(data, scene, max_keypoints=KEYPOINTS, progress="off")
    assert not again.built and calls == []
    assert torch.equal(again.features(3)[1], depth_refs.features(3)[1])
    with h5py.File(again.cache_path, "a") as f:
        f.attrs["data_fingerprint"] = "0123456789abcdef"  # as if the shards had been re-prepared
    with pytest.raises(DataError, match="stale"):
        ReferenceSet.open(data, scene, max_keypoints=KEYPOINTS, rebuild=False, progress="off")
    rebuilt = ReferenceSet.open(data, scene, max_keypoints=KEYPOINTS, progress="off")
    assert rebuilt.built and calls == [scene]
    assert not ReferenceSet.open(data, scene, max_keypoints=KEYPOINTS, progress="off").built


def test_a_changed_training_split_makes_the_cache_stale_a_changed_test_split_does_not(
    scene_copy, depth_refs, monkeypatch
):
    data, scene = scene_copy
    calls = _spy_compute(monkeypatch, depth_refs)
    path = data / scene / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["splits"]["test"]["shards"][0]["fingerprint"] = "f" * 64  # test poses rewritten
    path.write_text(json.dumps(manifest))
    assert not ReferenceSet.open(data, scene, max_keypoints=KEYPOINTS, progress="off").built
    manifest["splits"]["train"]["shards"][0]["fingerprint"] = "e" * 64
    path.write_text(json.dumps(manifest))
    assert ReferenceSet.open(data, scene, max_keypoints=KEYPOINTS, progress="off").built
    assert calls == [scene]


def test_a_cache_of_another_scene_is_refused(scene_copy, depth_refs):
    data, scene = scene_copy
    with h5py.File(data / scene / depth_refs.cache_path.name, "a") as f:
        f.attrs["scene"] = "kitchen"
    with pytest.raises(DataError, match="cache of scene 'kitchen', not 'refroom'"):
        ReferenceSet.open(data, scene, max_keypoints=KEYPOINTS, progress="off")


def test_subset_keeps_the_chosen_frames_features(depth_refs):
    sub = depth_refs.subset([5, 2])
    assert len(sub) == 2 and sub.seq.tolist() == depth_refs.seq[[5, 2]].tolist()
    for k, i in enumerate([5, 2]):
        f, world = sub.features(k)
        g, world2 = depth_refs.features(i)
        assert torch.equal(f["descriptors"], g["descriptors"]) and torch.equal(world, world2)
    assert torch.equal(sub.samples[0], depth_refs.samples[5])


def test_from_frames_lifts_in_the_colour_camera_then_the_label_world():
    g = torch.Generator().manual_seed(0)
    small = torch.rand(1, 3, 12, 16, generator=g)
    image = (
        (
            torch.nn.functional.interpolate(
                small, size=(96, 128), mode="bicubic", align_corners=False
            ).clamp(0, 1)
            * 255
        )
        .round()
        .to(torch.uint8)
    )
    K = torch.tensor([[100.0, 0, 63.5], [0, 100.0, 47.5], [0, 0, 1]], dtype=torch.float64)
    label_from_color = torch.eye(4, dtype=torch.float64)
    label_from_color[:3, 3] = torch.tensor([0.025, 0.0, 0.0])
    q, t = torch.tensor([[1.0, 0, 0, 0]]), torch.tensor([[1.0, 2.0, 3.0]])
    refs = ReferenceSet.from_frames(
        image, torch.full((1, 96, 128), 2.0), q, t, K, label_from_color, max_keypoints=100
    )
    f, world = refs.features(0)
    assert len(world) > 5 and torch.allclose(world[:, 2], torch.tensor(5.0, dtype=torch.float64))
    u = f["keypoints"][:, 0].double()
    assert torch.allclose(world[:, 0], 1.0 + 0.025 + (u - 63.5) / 100 * 2, atol=1e-5)
