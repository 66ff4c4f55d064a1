"""hgloc eval --truth: the trained-on pose set, the check of the sets asked for, the block."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from hgloc.errors import DataError
from hgloc.evaluation import truth
from hgloc.evaluation.truth import check_truth, trained_source, truth_summary
from hgloc.metrics import pose_errors, summarize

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


@pytest.mark.parametrize(
    ("ckpt", "source"),
    [
        ({"train_config": {"pose_source": "sfm"}}, "sfm"),
        ({"train_config": {"epochs": 3}}, None),
        ({"train_config": None}, None),
        ({}, None),
    ],
)
def test_trained_source(ckpt, source):
    assert trained_source(ckpt) == source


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
