"""Opening a scene's training split as references: the named refusals before any work."""

from __future__ import annotations

import json
import shutil

import pytest

from hgloc.core.errors import DataError
from hgloc.refine.build import frame_arrays, open_arrays, pack
from hgloc.refine.features import FeatureExtractor


def test_shards_without_depth_are_refused_naming_prepare_depth(tiny_data):
    data, scene = tiny_data  # prepared without --depth
    with pytest.raises(DataError, match=r"manifest\.json: no depth .*hgloc prepare --depth"):
        open_arrays(data, scene, FeatureExtractor(), None, 0.05, True, "off")
    assert not list((data / scene).glob("features-*"))


def test_a_scene_without_a_train_split_is_refused(depth_scene, tmp_path):
    data, scene, _ = depth_scene
    shutil.copytree(data / scene, tmp_path / scene)
    manifest = json.loads((tmp_path / scene / "manifest.json").read_text())
    del manifest["splits"]["train"]
    (tmp_path / scene / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DataError, match="no train split"):
        open_arrays(tmp_path, scene, FeatureExtractor(), None, 0.05, True, "off")


def test_an_unknown_pose_set_is_refused(depth_scene):
    data, scene, _ = depth_scene
    with pytest.raises(DataError, match="no pose set 'sfm'"):
        open_arrays(data, scene, FeatureExtractor(), "sfm", 0.05, True, "off")


def test_frame_arrays_keep_only_lifted_keypoints_and_pack_in_order(depth_scene):
    from hgloc.data.shards import ShardDataset

    data, scene, _ = depth_scene
    ds = ShardDataset(data, scene, "train", depth=True)
    s = ds[0]
    depth = s["depth"][0] / 1000.0
    depth[:, : depth.shape[1] // 2] = 0  # no depth on the left half
    kp, desc, pts = frame_arrays(
        FeatureExtractor(max_keypoints=300), s["image"], depth, ds.camera["K"].double(), 0.05
    )
    assert len(kp) > 5 and (kp[:, 0] > depth.shape[1] // 2).all() and (pts[:, 2] > 0).all()
    packed = pack(
        [(kp, desc, pts), (kp[:0], desc[:0], pts[:0]), (kp[:3], desc[:3], pts[:3])],
        [1, 1, 2],
        [0, 1, 0],
        128,
    )
    assert packed["offsets"].tolist() == [0, len(kp), len(kp), len(kp) + 3]
    assert packed["descriptors"].dtype.name == "float16" and len(packed["points"]) == len(kp) + 3
