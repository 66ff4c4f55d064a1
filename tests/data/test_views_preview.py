"""hgloc views: option checks, the frames chosen, and the files written on a tiny depth scene."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.data.readers.posefile import read_poses
from hgloc.data.shards import ShardDataset
from hgloc.data.views_preview import ViewsConfig, write_views
from hgloc.errors import DataError
from hgloc.synth import synth_scene

SCENE = "room"


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """One 5-frame train sequence (32x48 renders stored at 16x24), prepared with depth into
    ``depth/`` and without into ``plain/``."""
    root = tmp_path_factory.mktemp("views")
    synth_scene(root / "raw", scene=SCENE, train_seqs=(1,), test_seqs=(2,), frames=5, seed=0,
                image_size=(32, 48), progress=False)  # fmt: skip
    opts = {"root": root / "raw", "workers": 0, "image_size": 16, "progress": False}
    prepare(PrepareConfig(out=root / "depth", depth=True, depth_camera="synth", **opts))
    prepare(PrepareConfig(out=root / "plain", **opts))
    return root / "depth", root / "plain"


def _config(data, out, **kw):
    return ViewsConfig(data=data, scene=SCENE, out=out, **kw)


def test_defaults():
    c = ViewsConfig(data="d", scene="s", out="o")
    assert (c.count, c.split, c.view_shift, c.view_rot, c.seed) == (8, "train", 0.1, 5.0, 0)


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"count": 0}, "--count must be at least 1, got 0"),
        ({"count": -3}, "--count must be at least 1, got -3"),
        ({"view_shift": -0.1}, "--view-shift and --view-rot must be >= 0"),
        ({"view_rot": -1.0}, "--view-shift and --view-rot must be >= 0"),
    ],
)
def test_bad_options_are_refused_before_the_data_is_read(tmp_path, kw, message):
    with pytest.raises(ValueError) as err:
        write_views(_config(tmp_path / "nowhere", tmp_path / "out", **kw))
    assert str(err.value) == message
    assert not (tmp_path / "out").exists()


def test_a_scene_without_depth_is_refused(scenes, tmp_path):
    _, plain = scenes
    with pytest.raises(DataError, match="prepare --depth"):
        write_views(_config(plain, tmp_path / "out"))
    assert not (tmp_path / "out").exists()


def test_a_missing_scene_is_a_data_error(tmp_path):
    with pytest.raises(DataError):
        write_views(_config(tmp_path / "nowhere", tmp_path / "out"))


def test_writes_views_spread_over_the_split(scenes, tmp_path):
    data, _ = scenes
    out = tmp_path / "out"
    written = write_views(_config(data, out, count=3))
    names = ["view-0000.png", "view-0001.png", "view-0002.png"]
    assert written == [out / n for n in names] + [out / "poses.txt", out / "views.json"]
    assert sorted(p.name for p in out.iterdir()) == sorted([*names, "poses.txt", "views.json"])
    summary = json.loads((out / "views.json").read_text())
    assert (summary["scene"], summary["split"]) == (SCENE, "train")
    rows = summary["views"]
    # 3 of 5 frames spread evenly: the first, the middle, the last
    assert [(r["image"], r["seq"], r["frame"]) for r in rows] == [
        ("view-0000.png", 1, 0), ("view-0001.png", 1, 2), ("view-0002.png", 1, 4)
    ]  # fmt: skip
    assert all(0 < r["valid"] <= 1 for r in rows)
    # the PNGs are RGB at the stored size
    for name in names:
        with Image.open(out / name) as im:
            assert (im.mode, im.size) == ("RGB", (24, 16))
    # poses.txt lists the same moved poses as views.json, camera-to-world
    listed, q, t = read_poses(out / "poses.txt")
    assert listed == names
    np.testing.assert_allclose(q, [r["q"] for r in rows], atol=1e-6)
    np.testing.assert_allclose(t, [r["t"] for r in rows], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)


def test_count_one_takes_the_first_frame_and_test_split(scenes, tmp_path):
    data, _ = scenes
    write_views(_config(data, tmp_path / "a", count=1, split="test"))
    summary = json.loads((tmp_path / "a" / "views.json").read_text())
    assert summary["split"] == "test"
    assert [(r["seq"], r["frame"]) for r in summary["views"]] == [(2, 0)]


def test_no_motion_keeps_the_frames_poses(scenes, tmp_path):
    data, _ = scenes
    write_views(_config(data, tmp_path / "a", count=5, view_shift=0.0, view_rot=0.0))
    rows = json.loads((tmp_path / "a" / "views.json").read_text())["views"]
    ds = ShardDataset(data, SCENE, "train")
    q, t = ds.poses()
    ds.close()
    q_views = torch.tensor([r["q"] for r in rows])
    # the same rotation (up to the quaternion's sign) and position
    np.testing.assert_allclose(torch.abs((q_views * q).sum(1)).numpy(), 1.0, atol=1e-5)
    np.testing.assert_allclose([r["t"] for r in rows], t.numpy(), atol=1e-5)


def test_the_seed_decides_the_motions(scenes, tmp_path):
    data, _ = scenes

    def views(name, seed):
        write_views(_config(data, tmp_path / name, count=2, seed=seed))
        return json.loads((tmp_path / name / "views.json").read_text())["views"]

    a, b, c = views("a", 0), views("b", 0), views("c", 1)
    assert a == b
    assert [r["t"] for r in a] != [r["t"] for r in c]
    assert (tmp_path / "a" / "view-0000.png").read_bytes() == (
        tmp_path / "b" / "view-0000.png"
    ).read_bytes()
