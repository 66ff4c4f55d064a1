"""hgloc.inference.estimator: the one pose estimator (network stage, refinement stage, conventions)."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
import torch
from torch import nn

from hgloc.core.errors import HglocError
from hgloc.data.augment import EvalTransform
from hgloc.geometry import canonical_quaternion
from hgloc.inference import Estimate, PoseEstimator, PoseNetwork, valid_poses
from tests.helpers import dropout_model

MEAN, STD = (0.4, 0.5, 0.6), (0.2, 0.25, 0.3)


_model = dropout_model


@pytest.fixture(scope="module")
def model():
    return _model()


@pytest.fixture(scope="module")
def images():
    g = torch.Generator().manual_seed(1)
    return torch.randint(0, 256, (3, 3, 40, 48), generator=g, dtype=torch.uint8)


class _Fixed(nn.Module):
    """A model that returns the given raw outputs whatever the input."""

    def __init__(self, q, t):
        super().__init__()
        self.q, self.t = torch.as_tensor(q).float(), torch.as_tensor(t).float()
        self.anchor = nn.Parameter(torch.zeros(1))

    def forward(self, x):
        return self.q[: x.shape[0]] + 0 * self.anchor, self.t[: x.shape[0]]


def test_network_stage_is_crop_normalise_model_and_canonical_sign(model, images):
    est = PoseEstimator(model, (32, 32), MEAN, STD)(images)
    q, t = model(EvalTransform((32, 32), MEAN, STD)(images))
    assert torch.allclose(est.q, canonical_quaternion(q.float()), atol=1e-6)
    assert torch.allclose(est.t, t.float(), atol=1e-6)
    assert bool((est.q[:, 0] >= 0).all()) and bool(est.valid.all())
    assert est.refined is None and est.q_network is est.q and not est.spread


def test_images_of_several_sizes_are_cropped_one_by_one(model, images):
    estimator = PoseEstimator(model, (32, 32), MEAN, STD)
    wide = torch.randint(
        0, 256, (3, 40, 64), generator=torch.Generator().manual_seed(2), dtype=torch.uint8
    )
    batch = estimator([images[0], wide, images[1]])
    assert torch.allclose(batch.t[0], estimator(images[:1]).t[0], atol=1e-4)
    assert torch.allclose(batch.t[1], estimator(wide[None]).t[0], atol=1e-4)


def test_outputs_that_are_no_pose_are_invalid_and_nan():
    q = [[0.0, 0.0, 0.0, 0.0], [-1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]]
    t = [[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [float("nan"), 0.0, 0.0]]
    est = PoseEstimator(_Fixed(q, t), (4, 4), MEAN, STD)(torch.zeros(3, 3, 8, 8, dtype=torch.uint8))
    assert est.valid.tolist() == [False, True, False]
    assert bool(torch.isnan(est.q[0]).all())
    assert est.q[1].tolist() == [1.0, 0.0, 0.0, 0.0]  # the canonical sign
    assert valid_poses(torch.tensor(q), torch.tensor(t)).tolist() == [False, True, False]


def test_mc_dropout_gives_the_mean_pose_and_spread(model, images):
    est = PoseEstimator(model, (32, 32), MEAN, STD, samples=5, seed=3)(images)
    plain = PoseEstimator(model, (32, 32), MEAN, STD)(images)
    assert set(est.spread) == {"t_spread_m", "r_spread_deg", "q_single", "t_single"}
    assert torch.allclose(est.spread["t_single"], plain.t, atol=1e-6)
    assert bool((est.spread["t_spread_m"] > 0).all())
    again = PoseEstimator(model, (32, 32), MEAN, STD, samples=5, seed=3)(images)
    assert torch.equal(again.t, est.t)


def test_samples_without_dropout_are_refused():
    with pytest.raises(HglocError, match="no dropout layer"):
        PoseEstimator(_Fixed([[1.0, 0, 0, 0]], [[0.0, 0, 0]]), (4, 4), MEAN, STD, samples=3)


@dataclass
class _Result:
    q: torch.Tensor
    t: torch.Tensor
    accepted: bool
    reason: str


class _Shift:
    """A refiner double: accepts every second pose, moved by +1 m in x; records its calls."""

    def __init__(self):
        self.calls = []

    def refine(self, image, q, t):
        self.calls.append((tuple(image.shape), q.clone(), t.clone()))
        ok = len(self.calls) % 2 == 1
        return _Result(
            q.double(),
            t.double() + torch.tensor([1.0, 0, 0]),
            ok,
            "accepted" if ok else "too few inliers",
        )


def test_refinement_replaces_accepted_poses_and_keeps_the_network_s(model, images):
    refiner = _Shift()
    est = PoseEstimator(model, (32, 32), MEAN, STD, refiner=refiner)(images)
    net = PoseEstimator(model, (32, 32), MEAN, STD)(images)
    assert [c[0] for c in refiner.calls] == [(3, 40, 48)] * 3  # the whole image, not the crop
    assert torch.equal(est.t_network, net.t) and torch.equal(est.q_network, net.q)
    assert torch.allclose(est.t[0], net.t[0] + torch.tensor([1.0, 0, 0]))
    assert torch.equal(est.t[1], net.t[1])  # not accepted: the network's pose
    assert [r.reason for r in est.refined] == ["accepted", "too few inliers", "accepted"]


def test_invalid_poses_are_not_refined():
    refiner = _Shift()
    est = PoseEstimator(None, refiner=refiner)
    coarse = est.given(torch.tensor([[1.0, 0, 0, 0], [0.0, 0, 0, 0]]), torch.zeros(2, 3))
    out = est.refine(torch.zeros(2, 3, 8, 8, dtype=torch.uint8), coarse)
    assert len(refiner.calls) == 1 and out.refined[1] is None
    assert out.t[0].tolist() == [1.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="no model"):
        est.network(torch.zeros(1, 3, 8, 8, dtype=torch.uint8))
    with pytest.raises(ValueError, match="no refiner"):
        PoseEstimator(None).refine(torch.zeros(1, 3, 8, 8, dtype=torch.uint8), coarse)


def test_the_deploy_model_runs_the_same_network_stage(model):
    from hgloc.deploy.model import DeployModel

    deploy = DeployModel(model, (48, 64), 40, (32, 32), MEAN, STD)
    assert isinstance(deploy.network, PoseNetwork) and deploy.model is model
    assert not any(k.startswith("model.") for k in deploy.state_dict())  # one copy of weights
    image = torch.randint(
        0, 256, (2, 48, 64, 3), generator=torch.Generator().manual_seed(4), dtype=torch.uint8
    )
    from hgloc.data.augment import resize_smaller_side

    resized = resize_smaller_side(image.permute(0, 3, 1, 2), 40)
    est = PoseEstimator(model, (32, 32), MEAN, STD)(resized)
    q, t = deploy(image)
    assert torch.allclose(q, est.q, atol=1e-5) and torch.allclose(t, est.t, atol=1e-5)


def test_an_estimate_of_given_poses():
    est = PoseEstimator.given(torch.tensor([[-0.5, 0.5, 0.5, 0.5]]), torch.tensor([[1.0, 2, 3]]))
    assert isinstance(est, Estimate) and est.q.tolist() == [[0.5, -0.5, -0.5, -0.5]]
