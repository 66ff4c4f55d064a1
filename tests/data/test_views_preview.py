"""hgloc views: option checks, the frames chosen, and the files written on a tiny depth scene."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from hgloc.core.errors import DataError, HglocError
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.data.readers.posefile import read_poses
from hgloc.data.shards import ShardDataset
from hgloc.data.views_preview import ViewsConfig, write_views
from hgloc.synth import synth_scene

SCENE = "room"


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    """One 5-frame train sequence (32x48 renders stored at 16x24), prepared with depth into
    ``depth/`` and without into ``plain/``."""
    root = tmp_path_factory.mktemp("views")
    synth_scene(
        root / "raw",
        scene=SCENE,
        train_seqs=(1,),
        test_seqs=(2,),
        frames=5,
        seed=0,
        image_size=(32, 48),
        progress=False,
    )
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
        ({"count": 10_001}, "--count must be at most 10000, got 10001"),
        ({"view_shift": -0.1}, "--view-shift must be a finite value from 0 to 10 metres, got -0.1"),
        (
            {"view_shift": float("nan")},
            "--view-shift must be a finite value from 0 to 10 metres, got nan",
        ),
        (
            {"view_shift": 1e9},
            "--view-shift must be a finite value from 0 to 10 metres, got 1000000000.0",
        ),
        ({"view_rot": -1.0}, "--view-rot must be a finite value from 0 to 180 degrees, got -1.0"),
        ({"view_rot": 720.0}, "--view-rot must be a finite value from 0 to 180 degrees, got 720.0"),
        (
            {"view_rot": float("inf")},
            "--view-rot must be a finite value from 0 to 180 degrees, got inf",
        ),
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
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [*names, "poses.txt", "views.json", ".hgloc-outputs.json"]
    )
    summary = json.loads((out / "views.json").read_text())
    assert (summary["scene"], summary["split"]) == (SCENE, "train")
    rows = summary["views"]
    # 3 of 5 frames spread evenly: the first, the middle, the last
    assert [(r["image"], r["seq"], r["frame"]) for r in rows] == [
        ("view-0000.png", 1, 0),
        ("view-0001.png", 1, 2),
        ("view-0002.png", 1, 4),
    ]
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


@pytest.mark.parametrize(
    ("flag", "value"),
    [
        ("--view-shift", "nan"),
        ("--view-rot", "720"),
        ("--view-shift", "1e9"),
        ("--count", "100000000"),
    ],
)
def test_out_of_bounds_flags_are_usage_errors_naming_the_flag(
    scenes, tmp_path, capsys, flag, value
):
    from hgloc.cli.main import main

    data, _ = scenes
    argv = ["views", str(data), "--scene", SCENE, "--out", str(tmp_path / "out"), flag, value]
    assert main(argv) == 2
    assert f"hgloc views: error: {flag} must be" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_foreign_files_are_refused_every_one_named(scenes, tmp_path):
    """The user's own poses.txt, view-0000.png and views.json were overwritten (exit 0)."""
    data, _ = scenes
    out = tmp_path / "out"
    out.mkdir()
    mine = {
        "poses.txt": b"view-0000.png 1 0 0 0 0 0 0\n",
        "view-0000.png": b"\x89PNG mine",
        "views.json": b'{"scene": "room", "split": "train", "views": []}\n',
    }
    for name, content in mine.items():
        (out / name).write_bytes(content)
    with pytest.raises(HglocError) as err:
        write_views(_config(data, out, count=2))
    msg = str(err.value)
    assert msg.startswith("3 files exist that are not a file hgloc views wrote: ")
    assert all(str(out / name) in msg for name in mine) and "pick another --out" in msg
    assert {p.name: p.read_bytes() for p in out.iterdir()} == mine


def test_a_rerun_replaces_its_own_views_and_removes_the_extra_ones(scenes, tmp_path):
    """A rerun with a smaller --count left stale views beside a shorter poses.txt."""
    data, _ = scenes
    out = tmp_path / "out"
    write_views(_config(data, out, count=5))
    (out / "view-0004.png").write_bytes(b"edited by the user")  # no longer hgloc's
    (out / "notes.txt").write_text("mine")
    write_views(_config(data, out, count=2, seed=1))
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        ".hgloc-outputs.json",
        "notes.txt",
        "poses.txt",
        "view-0000.png",
        "view-0001.png",
        "view-0004.png",
        "views.json",
    ]
    assert read_poses(out / "poses.txt")[0] == ["view-0000.png", "view-0001.png"]
    assert (out / "view-0004.png").read_bytes() == b"edited by the user"
    with pytest.raises(HglocError, match="view-0004.png: exists and is not"):
        write_views(_config(data, out, count=5))


def test_views_are_written_in_chunks(scenes, tmp_path, monkeypatch):
    """Every frame was read and warped at once: --count 100000000 grew past 8 GB."""
    import hgloc.data.views_preview as vp

    data, _ = scenes
    monkeypatch.setattr(vp, "CHUNK", 2)
    sizes = []
    warp = vp.NovelViews.warp
    monkeypatch.setattr(
        vp.NovelViews,
        "warp",
        lambda self, image, *a: (sizes.append(len(image)), warp(self, image, *a))[1],
    )
    write_views(_config(data, tmp_path / "out", count=5))
    assert sizes == [2, 2, 1]
    assert read_poses(tmp_path / "out" / "poses.txt")[0][-1] == "view-0004.png"


def test_a_killed_runs_temporary_files_are_removed_once(scenes, tmp_path):
    from tests.helpers import dead_pid

    data, _ = scenes
    out = tmp_path / "out"
    out.mkdir()
    stale = out / f".view-0000.png.tmp-{dead_pid()}.png"
    stale.write_bytes(b"half")
    write_views(_config(data, out, count=2))
    assert not stale.exists()
