"""A manifest is untrusted input: shard paths, frame counts, statistics and the depth camera
checked by load_manifest, each refusal naming the manifest and the key (issue 29, item 4)."""

from __future__ import annotations

import copy
import json
import math

import pytest

from hgloc.core.errors import DataError
from hgloc.data.prepare.manifest_check import MAX_MANIFEST_BYTES, check_manifest, check_shard_file
from hgloc.data.prepare.schema import MANIFEST_NAME, SCHEMA_VERSION, is_manifest, load_manifest

EYE = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]


def good() -> dict:
    """A manifest as prepare writes it (two splits, depth), trimmed to what is checked."""
    shard = {"file": "train-00000.h5", "frames": 40, "fingerprint": "f"}
    return {
        "schema_version": SCHEMA_VERSION,
        "scene": "s",
        "image_size": [32, 42],
        "mean": [0.4, 0.4, 0.3],
        "std": [0.2, 0.2, 0.1],
        "skipped": [],
        "source": {},
        "source_image_size": [48, 64],
        "default_beta": 1.4,
        "pose_sources": ["original", "sfm"],
        "splits": {
            "train": {"frames": 40, "shards": [shard]},
            "test": {"frames": 12, "shards": [{**shard, "file": "test-00000.h5", "frames": 12}]},
        },
        "depth": {
            "registered": True,
            "camera": "synth",
            "image_size": [32, 42],
            "intrinsics": {"fx": 38.4, "fy": 39.0, "cx": 20.8, "cy": 15.8},
            "label_from_color": EYE,
        },
    }


def _set(m: dict, key: str, value) -> dict:
    m = copy.deepcopy(m)
    *parents, last = key.split(".")
    node = m
    for part in parents:
        node = node[int(part)] if part.isdigit() else node[part]
    node[int(last) if last.isdigit() else last] = value
    return m


def test_the_manifest_prepare_writes_is_accepted(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / MANIFEST_NAME).write_text(json.dumps(good()))
    assert load_manifest(tmp_path, "s")["splits"]["train"]["frames"] == 40


@pytest.mark.parametrize(
    "name",
    [
        "../../x.h5",
        "/etc/passwd",
        "/tmp/train-00000.h5",
        "sub/train-00000.h5",
        "..",
        "a\\..\\b.h5",
        "x.txt",
        3,
        "",
    ],
)
def test_shard_files_outside_the_scene_folder_are_refused(tmp_path, name):
    (tmp_path / "s").mkdir()
    path = tmp_path / "s" / MANIFEST_NAME
    path.write_text(json.dumps(_set(good(), "splits.train.shards.0.file", name)))
    with pytest.raises(DataError) as err:
        load_manifest(tmp_path, "s")
    msg = str(err.value)
    assert msg.startswith(f"{path}: splits.train.shards[0].file: {name!r} is not a shard file")
    assert err.value.exit_code == 1


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("splits.train.frames", 41, "splits.train.frames: says 41 frames, its shards list 40"),
        ("splits.train.shards.0.frames", -1, "splits.train.shards[0].frames: -1 is not a whole"),
        ("splits.test.frames", 12.5, "splits.test.frames: 12.5 is not a whole number"),
        ("splits.test.names", ["a"], "splits.test.names: not a list of 12 frame names"),
        ("mean", [math.nan, 0.4, 0.3], "mean: [nan, 0.4, 0.3] holds nan (finite values"),
        ("mean", [0.4, 0.3], "mean: [0.4, 0.3] is not a list of 3 numbers"),
        ("std", [0.2, 0.0, 0.1], "std: [0.2, 0.0, 0.1] holds 0.0 (finite and > 0"),
        ("std", [0.2, -1, math.inf], "std: [0.2, -1, inf] holds -1 (finite and > 0"),
        ("image_size", [0, 42], "image_size[0]: 0 is not a whole number >= 1"),
        ("depth.intrinsics.fx", 0.0, "depth.intrinsics.fx: 0.0 (a number finite and > 0"),
        ("depth.intrinsics.fy", -39.0, "depth.intrinsics.fy: -39.0 (a number finite and > 0"),
        ("depth.intrinsics.cx", math.nan, "depth.intrinsics.cx: nan (a number finite expected"),
        ("depth.intrinsics.cy", "15", "depth.intrinsics.cy: '15' (a number finite expected"),
        (
            "depth.label_from_color",
            [[2.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
            "depth.label_from_color: its rotation is not orthonormal",
        ),
        (
            "depth.label_from_color",
            [[-1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
            "depth.label_from_color: its rotation is not orthonormal with determinant +1",
        ),
        (
            "depth.label_from_color",
            [[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]],
            "depth.label_from_color: last row [0.0, 0.0, 1.0, 1.0], expected [0, 0, 0, 1]",
        ),
        ("depth.label_from_color", [[1.0, 0], [0, 1]], "depth.label_from_color: not a 4x4"),
        ("depth.label_from_color", None, "depth.label_from_color: not a 4x4"),
        ("source_image_size", [480, -640], "source_image_size[1]: -640 is not a whole number"),
        ("default_beta", math.nan, "default_beta: [nan] holds nan (finite and > 0"),
        ("default_beta", 0, "default_beta: [0] holds 0 (finite and > 0"),
        (
            "pose_sources",
            ["original", "original"],
            "pose_sources: ['original', 'original'] is not a list of distinct pose-set names",
        ),
        ("pose_sources", ["../x"], "pose_sources: ['../x'] is not a list of distinct"),
    ],
)
def test_untrusted_values_are_refused_naming_the_manifest_and_the_key(key, value, message):
    with pytest.raises(DataError) as err:
        check_manifest("D/s/manifest.json", _set(good(), key, value))
    assert str(err.value).startswith(f"D/s/manifest.json: {message}"), str(err.value)
    assert str(err.value).endswith("prepare the scene again with `hgloc prepare`")


def test_depth_that_is_not_registered_is_left_to_depth_camera():
    check_manifest("m", _set(good(), "depth", {"registered": False}))


def test_check_shard_file_returns_a_plain_name():
    assert check_shard_file("m", "k", "test-00003.h5") == "test-00003.h5"


def test_a_manifest_nested_too_deeply_or_too_large_is_unreadable_not_a_traceback(tmp_path):
    (tmp_path / "s").mkdir()
    path = tmp_path / "s" / MANIFEST_NAME
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(DataError, match=r"manifest.json: unreadable manifest \(JSON nested too "):
        load_manifest(tmp_path, "s")
    assert not is_manifest(path)  # prepare's check of what is in its way
    with open(path, "wb") as f:
        f.truncate(MAX_MANIFEST_BYTES + 1)  # sparse: no disk used
    with pytest.raises(DataError, match=rf"manifest.json: {MAX_MANIFEST_BYTES + 1} bytes, more "):
        load_manifest(tmp_path, "s")
