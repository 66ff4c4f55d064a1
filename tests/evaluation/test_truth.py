"""hgloc eval --truth (the trained-on pose set, the check of the sets asked for, the block) and
the dataset truths of hgloc score --truth DIR (7-Scenes, 12-Scenes, prepared scenes)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from hgloc.core.errors import DataError
from hgloc.data.readers.sevenscenes.layout import COLOR_FROM_DEPTH, format_pose, parse_pose
from hgloc.data.shards import ShardDataset
from hgloc.evaluation import truth
from hgloc.evaluation.truth import check_truth, truth_summary
from hgloc.geometry import matrix_to_pose
from hgloc.metrics import pose_errors, summarize
from tests.helpers import (
    random_poses,
    sevenscenes_pose_folder,
    tiny_checkpoint,
    twelvescenes_pose_folder,
    write_pgt_files,
)

SEQ, FRAME = np.array([3, 3, 4]), np.array([0, 1, 0])
Q_TRUE = torch.tensor([[1.0, 0, 0, 0]] * 3)
T_TRUE = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.0, 2.0, 0]])


class FakeShards:
    """The parts of :class:`~hgloc.data.shards.ShardDataset` that truth.py uses."""

    opened: list = []
    sets = {
        "original": (SEQ, FRAME, Q_TRUE, T_TRUE),
        "sfm": (SEQ, FRAME, Q_TRUE, T_TRUE + torch.tensor([0.1, 0.0, 0.0])),
        "shuffled": (SEQ[::-1].copy(), FRAME[::-1].copy(), Q_TRUE, T_TRUE),
        "shorter": (SEQ[:2], FRAME[:2], Q_TRUE[:2], T_TRUE[:2]),
    }

    def __init__(self, root, scene, split, pose_source=None, manifest=None):
        self.root, self.scene, self.split = Path(root), scene, split
        self.pose_source = pose_source or "original"
        self.manifest = manifest if manifest is not None else {}
        self.closed = False
        FakeShards.opened.append(self)

    def frame_ids(self):
        seq, frame, _, _ = self.sets[self.pose_source]
        return seq.copy(), frame.copy()

    def poses(self):
        _, _, q, t = self.sets[self.pose_source]
        return q.clone(), t.clone()

    def close(self):
        self.closed = True


@pytest.fixture
def shards(monkeypatch):
    FakeShards.opened = []
    monkeypatch.setattr(truth, "ShardDataset", FakeShards)
    return FakeShards


def _pred(t_shift=(0.0, 0.0, 0.0)):
    return {
        "seq": torch.from_numpy(SEQ),
        "frame": torch.from_numpy(FRAME),
        "q_pred": Q_TRUE.clone(),
        "t_pred": T_TRUE + torch.tensor(t_shift),
    }


@pytest.fixture(scope="module")
def sfm_first(tmp_path_factory):
    """A tiny scene prepared with ``--pose-source sfm,original``, its sfm poses 100 m away."""
    from hgloc.cli.main import main
    from hgloc.synth import synth_scene

    root = tmp_path_factory.mktemp("sfm_first")
    synth_scene(
        root / "raw",
        scene="room",
        train_seqs=(1,),
        test_seqs=(3,),
        frames=4,
        seed=0,
        image_size=(48, 64),
        progress=False,
    )
    write_pgt_files(root / "raw" / "room", root / "pgt" / "sfm" / "7scenes", shift=(100, 0, 0))
    assert (
        main(
            [
                "prepare",
                "--root",
                str(root / "raw"),
                "--out",
                str(root / "data"),
                "--workers",
                "0",
                "--image-size",
                "32",
                "--no-progress",
                "--pose-source",
                "sfm,original",
                "--pgt",
                str(root / "pgt"),
            ]
        )
        == 0
    )
    return root / "data"


def test_checkpoint_from_before_pose_sets_is_scored_against_original(sfm_first, tmp_path):
    """It scored against the manifest's first set (here sfm, 100 m off) instead."""
    from hgloc.evaluation.evaluate import EvalConfig, evaluate

    old = tiny_checkpoint((sfm_first, "room"), tmp_path / "old.pt")  # no pose_source at all
    out = tmp_path / "eval"
    summary = evaluate(
        EvalConfig(
            checkpoint=old,
            data=sfm_first,
            out=out,
            device="cpu",
            truth=("sfm", "original"),
            progress="off",
        )
    )
    block = summary["truth"]
    assert summary["pose_source"] == "original" and block["trained_on"] == "original"
    assert summary["median_translation_m"] == block["sources"]["original"]["median_translation_m"]
    assert block["sources"]["sfm"]["median_translation_m"] > 50 > summary["median_translation_m"]
    assert json.loads((out / "summary.json").read_text())["pose_source"] == "original"


def test_check_truth_accepts_the_sets_the_scene_has(shards):
    ds = shards("/d", "room", "test", manifest={"pose_sources": ["original", "sfm"]})
    assert check_truth(ds, ["sfm", "original"]) is None
    assert check_truth(ds, []) is None


def test_check_truth_without_pose_sources_has_original(shards):
    ds = shards("/d", "room", "test", manifest={})
    assert check_truth(ds, ["original"]) is None
    with pytest.raises(DataError) as err:
        check_truth(ds, ["sfm"])
    assert str(err.value) == (
        f"{Path('/d/room/manifest.json')}: --truth sfm: no such pose set (has: original; "
        "`hgloc prepare --pose-source` stores others)"
    )


def test_check_truth_names_every_missing_set_and_those_it_has(shards):
    ds = shards("/d", "room", "test", manifest={"pose_sources": ["original", "sfm"]})
    with pytest.raises(DataError) as err:
        check_truth(ds, ["pgt", "sfm", "colmap"])
    assert str(err.value) == (
        f"{Path('/d/room/manifest.json')}: --truth pgt,colmap: no such pose set (has: "
        "original, sfm; `hgloc prepare --pose-source` stores others)"
    )


def test_truth_summary_measures_the_predictions_against_each_set(shards):
    ds = shards("/d", "room", "test", pose_source="sfm")
    block = truth_summary(ds, ["original", "sfm"], _pred())
    assert block["trained_on"] == "sfm"
    assert list(block["sources"]) == ["original", "sfm"]
    assert block["sources"]["original"] == summarize(*pose_errors(Q_TRUE, T_TRUE, Q_TRUE, T_TRUE))
    original, sfm = block["sources"]["original"], block["sources"]["sfm"]
    assert original["frames"] == sfm["frames"] == 3
    assert original["median_translation_m"] == 0.0
    assert sfm["median_translation_m"] == pytest.approx(0.1)
    assert sfm["mean_translation_m"] == pytest.approx(0.1)
    # every set was opened on the same root, scene and split, and closed
    others = shards.opened[1:]
    assert [(o.root, o.scene, o.split, o.pose_source) for o in others] == [
        (Path("/d"), "room", "test", "original"),
        (Path("/d"), "room", "test", "sfm"),
    ]
    assert all(o.closed for o in others)


def test_truth_summary_of_no_sets_is_an_empty_block(shards):
    ds = shards("/d", "room", "test")
    assert truth_summary(ds, [], _pred()) == {"trained_on": "original", "sources": {}}


@pytest.mark.parametrize("source", ["shuffled", "shorter"])
def test_truth_summary_refuses_a_set_of_other_frames(shards, source):
    ds = shards("/d", "room", "test")
    with pytest.raises(DataError) as err:
        truth_summary(ds, ["original", source], _pred())
    assert str(err.value) == f"{Path('/d/room')}: pose set {source!r} lists other frames"


# -- dataset_truth: hgloc score --truth DIR -----------------------------------------------------


def _expected(T) -> tuple[list, list]:
    """``(q, t)`` camera-to-world of the matrix as a pose file stores it (``%.7e``)."""

    q, t = matrix_to_pose(torch.from_numpy(parse_pose(format_pose(T))))
    return q.tolist(), t.tolist()


def _assert_poses(got: dict, want: dict, atol: float = 1e-9) -> None:
    assert sorted(got) == sorted(want)
    for name, (q, t) in want.items():
        np.testing.assert_allclose(got[name][0], q, atol=atol, err_msg=name)
        np.testing.assert_allclose(got[name][1], t, atol=atol, err_msg=name)


def test_a_sevenscenes_root_gives_each_scenes_test_poses_of_the_depth_camera(tmp_path):
    poses = {
        "chess": dict(zip([(3, 0), (3, 1), (4, 0)], random_poses(3, seed=1))),
        "fire": dict(zip([(2, 7)], random_poses(1, seed=2))),
    }
    for scene, table in poses.items():
        sevenscenes_pose_folder(tmp_path / scene, table)
    got = truth.dataset_truth(tmp_path)
    assert list(got) == ["chess", "fire"]
    for scene, table in poses.items():
        want = {f"seq-{s:02d}/frame-{f:06d}.color.png": _expected(T) for (s, f), T in table.items()}
        _assert_poses(got[scene], want)
    # One scene folder alone gives that scene.
    assert list(truth.dataset_truth(tmp_path / "fire")) == ["fire"]


def test_a_sevenscenes_folders_dslam_poses_are_the_rgb_cameras(tmp_path):

    table = dict(zip([(3, 0), (3, 1)], random_poses(2, seed=3)))
    scene = sevenscenes_pose_folder(tmp_path / "chess", table)
    got = truth.dataset_truth(scene, "dslam")["chess"]
    depth_from_color = np.linalg.inv(np.array(COLOR_FROM_DEPTH))
    for (s, f), T in table.items():
        q, t = matrix_to_pose(torch.from_numpy(T @ depth_from_color))
        name = f"seq-{s:02d}/frame-{f:06d}.color.png"
        np.testing.assert_allclose(got[name][0], q.tolist(), atol=1e-6)
        np.testing.assert_allclose(got[name][1], t.tolist(), atol=1e-6)
        # The RGB camera sits ~2.56 cm from the depth camera.
        assert np.linalg.norm(np.subtract(got[name][1], T[:3, 3])) == pytest.approx(
            0.0256, abs=2e-4
        )
    with pytest.raises(DataError) as err:
        truth.dataset_truth(scene, "sfm")
    assert str(err.value).startswith(
        f"{scene}: --pose-source sfm: a 7-Scenes folder gives original and dslam poses"
    )


def test_a_twelvescenes_room_leaves_out_its_frames_without_a_pose(tmp_path):

    mats = list(random_poses(5, seed=4))
    mats[1] = None  # an INF pose in the test split
    room = twelvescenes_pose_folder(tmp_path / "apt1" / "kitchen", mats, test_frames=3)
    got = truth.dataset_truth(tmp_path)
    assert list(got) == ["apt1-kitchen"]
    want = {f"data/frame-{n:06d}.color.jpg": _expected(mats[n]) for n in (0, 2)}
    _assert_poses(got["apt1-kitchen"], want)
    assert list(truth.dataset_truth(room)) == ["apt1-kitchen"]
    with pytest.raises(DataError, match="a 12-Scenes folder gives original poses"):
        truth.dataset_truth(room, "dslam")


def test_a_prepared_dataset_gives_its_shards_test_poses_by_eval_names(tiny_data):

    data, scene = tiny_data
    ds = ShardDataset(data, scene, "test")
    (seq, frame), (q, t) = ds.frame_ids(), ds.poses()
    want = {
        f"seq-{s:02d}/frame-{f:06d}.color.png": (qi, ti)
        for s, f, qi, ti in zip(seq, frame, q.tolist(), t.tolist())
    }
    for path in (data, data / scene):  # the prepare output folder, or one scene of it
        got = truth.dataset_truth(path)
        assert list(got) == [scene]
        _assert_poses(got[scene], want, atol=0)
    assert truth.dataset_truth(data, "original").keys() == {scene}
    with pytest.raises(DataError, match=r"manifest.json: no pose set 'sfm' \(has: original"):
        truth.dataset_truth(data, "sfm")


def test_a_folder_that_is_no_dataset_gives_none(tmp_path):
    (tmp_path / "notes.txt").write_text("hello\n")
    assert truth.dataset_truth(tmp_path) is None
