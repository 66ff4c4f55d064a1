"""hgloc.training.loop: exact resume, the checkpoint policy, test monitoring that changes no weight."""

from __future__ import annotations

import shutil

import h5py
import numpy as np
import torch

from hgloc.checkpoint import load_checkpoint
from hgloc.training.train import train
from tests import helpers

_config = helpers.small_config
_records = helpers.metrics_records


def test_resume_gives_identical_weights(tiny_data, tmp_path):
    data, scene = tiny_data
    straight = train(_config(data, scene, tmp_path / "a", epochs=2))
    train(_config(data, scene, tmp_path / "b", epochs=1))
    resumed = train(_config(data, scene, tmp_path / "b", epochs=2, resume=True))
    a, b = load_checkpoint(straight / "last.pt"), load_checkpoint(resumed / "last.pt")
    assert a["model"].keys() == b["model"].keys()
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert [r["epoch"] for r in _records(resumed)] == [1, 2]
    assert _records(straight)[1]["loss"] == _records(resumed)[1]["loss"]


_protocol_config = helpers.protocol_config


def _scramble_test_poses(data, scene, seed=0) -> None:
    rng = np.random.default_rng(seed)
    for shard in sorted((data / scene).glob("test-*.h5")):
        with h5py.File(shard, "r+") as f:
            n = f["q"].shape[0]
            q = rng.normal(size=(n, 4)).astype(np.float32)
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            q[q[:, 0] < 0] *= -1
            f["q"][...] = q
            f["t"][...] = rng.uniform(-5, 5, size=(n, 3)).astype(np.float32)


def test_no_checkpoint_depends_on_the_test_split(tiny_data, tmp_path):
    data, scene = tiny_data
    other = tmp_path / "scrambled"
    shutil.copytree(data, other)
    _scramble_test_poses(other, scene)
    # Test monitoring on: it is recorded, yet it must not change a single weight.
    a = train(_protocol_config(data, scene, tmp_path / "a", monitor_test=True))
    b = train(_protocol_config(other, scene, tmp_path / "b", monitor_test=True))
    assert _records(a)[-1]["test"] != _records(b)[-1]["test"]  # the test poses did change
    for name in ("last.pt", "final.pt"):
        wa, wb = load_checkpoint(a / name)["model"], load_checkpoint(b / name)["model"]
        assert wa.keys() == wb.keys()
        for k in wa:
            assert torch.equal(wa[k], wb[k]), (name, k)
    assert not (a / "best.pt").exists() and not (b / "best.pt").exists()
    final = load_checkpoint(a / "final.pt")
    assert final["selected_on"] == "end of schedule" and final["epoch"] == 2
    assert "optimizer" not in final and "optimizer" in load_checkpoint(a / "last.pt")
    assert "val" not in _records(a)[-1]  # "val" only ever means held-out training frames


def test_last_pt_is_written_by_time_not_every_epoch(straight):
    run, seen = straight
    assert seen == [("last.pt", 5), ("final.pt", 5)]  # once, at the end
    assert [r["epoch"] for r in _records(run)] == [1, 2, 3, 4, 5]  # one record per epoch
    assert "position" not in torch.load(run / "last.pt", weights_only=True)
