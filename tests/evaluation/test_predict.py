"""hgloc.evaluation.predict: the estimator over a split's frames, with their true poses and numbers."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
import torch

from hgloc.checkpoint import load_checkpoint, model_from_checkpoint
from hgloc.core.errors import DataError
from hgloc.data.shards import ShardDataset
from hgloc.evaluation.predict import predict


@pytest.fixture(scope="module")
def setup(tiny_data, tiny_run):
    data, scene = tiny_data
    ckpt = load_checkpoint(tiny_run / "final.pt")
    ds = ShardDataset(data, scene, "test")
    return model_from_checkpoint(ckpt), ds, tuple(ckpt["crop_size"]), ckpt["stats"]


def test_rows_of_every_frame_in_order(setup):
    model, ds, crop, stats = setup
    model.train()
    pred = predict(model, ds, crop, stats["mean"], stats["std"], torch.device("cpu"), batch_size=3)
    assert model.training  # the mode it came in is given back
    n = len(ds)
    assert pred["q_pred"].shape == (n, 4) and pred["t_pred"].shape == (n, 3)
    q, t = ds.poses()
    assert torch.equal(pred["q_true"], q) and torch.equal(pred["t_true"], t)
    assert pred["frame"].tolist() == ds.frame_ids()[1].tolist()
    whole = predict(
        model, ds, crop, stats["mean"], stats["std"], torch.device("cpu"), batch_size=64
    )
    assert torch.allclose(whole["t_pred"], pred["t_pred"], atol=1e-5)  # batching changes nothing


@dataclass
class _Kept:
    q: torch.Tensor
    t: torch.Tensor
    accepted: bool = False
    reason: str = "too few inliers"
    inliers: int = 0
    matches: int = 0


class _KeepAll:
    def refine(self, image, q, t):
        return _Kept(q, t)


def test_a_refiner_adds_the_network_s_poses_and_its_results(setup):
    model, ds, crop, stats = setup
    pred = predict(
        model, ds, crop, stats["mean"], stats["std"], torch.device("cpu"), refiner=_KeepAll()
    )
    assert torch.equal(pred["q_network"], pred["q_pred"])  # nothing accepted: the network's
    assert len(pred["refined"]) == len(ds) and pred["refine_seconds"].ndim == 0


def test_an_empty_split_is_an_error(setup):
    model, ds, crop, stats = setup
    empty = torch.utils.data.Subset(ds, [])
    with pytest.raises(DataError, match="no frames"):
        predict(model, empty, crop, stats["mean"], stats["std"], torch.device("cpu"))
