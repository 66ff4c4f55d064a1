"""Refiner: coarse poses 0.2 m / 8 deg off come back near the truth; reasons; determinism."""

from __future__ import annotations

import statistics

import pytest
import torch

from hgloc.core.errors import DataError
from hgloc.data.shards import ShardDataset
from hgloc.geometry import matrix_to_pose, pose_to_matrix, rotation_error_deg, translation_error
from hgloc.refine import RefineConfig, Refiner
from hgloc.refine import refiner as refiner_module
from hgloc.views import perturbation


@pytest.fixture(scope="module")
def queries(depth_scene):
    """The test frames with coarse poses 0.2 m / 8 deg off: ``(images, q, t, q0, t0)``."""
    data, scene, _ = depth_scene
    test = ShardDataset(data, scene, "test")
    images = torch.stack([test[i]["image"] for i in range(len(test))])
    q, t = (x.double() for x in test.poses())
    g = torch.Generator().manual_seed(0)
    d, a = (torch.randn(len(q), 3, generator=g, dtype=torch.float64) for _ in range(2))
    P = perturbation(
        0.2 * d / d.norm(dim=1, keepdim=True), torch.pi / 22.5 * a / a.norm(dim=1, keepdim=True)
    )
    q0, t0 = matrix_to_pose(pose_to_matrix(q, t) @ P)
    return images, q, t, q0, t0


def test_coarse_poses_come_back_near_the_truth(depth_refs, queries):
    images, q, t, q0, t0 = queries
    assert torch.allclose(translation_error(t0, t), torch.tensor(0.2, dtype=torch.float64))
    results = Refiner(depth_refs, RefineConfig(min_inliers=12)).refine_many(images, q0, t0)
    t_err = [float(translation_error(r.t, t[i])) for i, r in enumerate(results)]
    r_err = [float(rotation_error_deg(r.q, q[i])) for i, r in enumerate(results)]
    assert sum(r.accepted for r in results) >= 0.8 * len(results)
    assert statistics.median(t_err) < 0.01 and statistics.median(r_err) < 0.5
    for i, r in enumerate(results):
        assert (
            r.q.dtype == torch.float64
            and r.q[0] >= 0
            and r.reason in ("accepted", "too few inliers")
        )
        assert len(r.references) == 3 and r.matches >= r.inliers
        if not r.accepted:  # never a worse pose silently: the coarse one, as given
            assert torch.allclose(r.q, q0[i]) and torch.allclose(r.t, t0[i])


def test_the_same_inputs_give_the_same_pose(depth_refs, queries):
    images, _, _, q0, t0 = queries
    a = Refiner(depth_refs).refine(images[2], q0[2], t0[2])
    b = Refiner(depth_refs).refine(images[2], q0[2], t0[2])
    assert torch.equal(a.q, b.q) and torch.equal(a.t, b.t) and a.inliers == b.inliers


def test_a_query_of_another_size_is_refused_naming_both(depth_refs, queries):
    images, _, _, q0, t0 = queries
    with pytest.raises(DataError, match=r"query image is 60x80 .* for 120x160"):
        Refiner(depth_refs).refine(images[0][:, ::2, ::2].contiguous(), q0[0], t0[0])
    with pytest.raises(DataError, match="uint8"):
        Refiner(depth_refs).refine(images[0].float(), q0[0], t0[0])


def test_no_reference_when_the_coarse_camera_sees_none_of_them(depth_refs, queries):
    images, _, _, q0, t0 = queries
    res = Refiner(depth_refs).refine(images[0], q0[0], t0[0] + 100.0)
    assert (res.reason, res.accepted, res.references, res.matches) == ("no reference", False, [], 0)
    assert torch.allclose(res.t, t0[0] + 100.0)


def test_too_few_matches_on_a_blank_image(depth_refs, queries):
    images, _, _, q0, t0 = queries
    res = Refiner(depth_refs).refine(torch.full_like(images[0], 128), q0[0], t0[0])
    assert res.reason == "too few matches" and not res.accepted and res.inliers == 0


def test_too_few_inliers_and_moved_too_far_keep_the_coarse_pose(depth_refs, queries, monkeypatch):
    images, q, t, q0, t0 = queries
    far = Refiner(depth_refs, RefineConfig(min_inliers=12, max_move_m=0.05)).refine(
        images[3], q0[3], t0[3]
    )
    assert far.reason == "moved too far" and far.moved_m > 0.05 and torch.equal(far.t, t0[3])
    real = refiner_module.solve_pnp

    def few(*args, **kwargs):
        T, mask = real(*args, **kwargs)
        mask[:] = False
        mask[:5] = True
        return T, mask

    monkeypatch.setattr(refiner_module, "solve_pnp", few)
    res = Refiner(depth_refs, RefineConfig(min_inliers=12)).refine(images[3], q0[3], t0[3])
    assert res.reason == "too few inliers" and res.inliers == 5 and torch.equal(res.q, q0[3])


def test_labels_of_another_camera_are_composed_both_ways(depth_scene):
    """A label camera 4 cm and 3 deg off the colour one (as 7-Scenes' depth camera): the
    refined label is the true colour pose times inv(label_from_color), not the colour pose."""
    from hgloc.refine import ReferenceSet

    data, scene, _ = depth_scene
    train = ShardDataset(data, scene, "train", depth=True)
    frames = [train[i] for i in range(10)]  # sequence 1
    images = torch.stack([f["image"] for f in frames])
    depths = torch.stack([f["depth"][0] / 1000.0 for f in frames]).double()
    q_col, t_col = (torch.stack([f[k] for f in frames]).double() for k in ("q", "t"))
    label_from_color = perturbation(
        torch.tensor([[0.04, 0.0, 0.0]]), torch.tensor([[0.0, 0.05, 0.0]])
    )[0].double()
    world_from_label = pose_to_matrix(q_col, t_col) @ torch.linalg.inv(label_from_color)
    q_lab, t_lab = matrix_to_pose(world_from_label)
    refs = ReferenceSet.from_frames(
        images, depths, q_lab, t_lab, train.camera["K"], label_from_color, max_keypoints=300
    )
    query = 5
    refiner = Refiner(
        refs.subset([i for i in range(len(frames)) if i != query]), RefineConfig(min_inliers=12)
    )
    moved = (
        pose_to_matrix(q_lab[query], t_lab[query])
        @ perturbation(torch.tensor([[0.1, 0.0, 0.05]]), torch.tensor([[0.0, 0.0, 0.06]]))[
            0
        ].double()
    )
    res = refiner.refine(images[query], *matrix_to_pose(moved))
    assert res.accepted
    assert float(translation_error(res.t, t_lab[query])) < 0.01
    assert float(rotation_error_deg(res.q, q_lab[query])) < 0.5
    assert float(rotation_error_deg(res.q, q_col[query])) > 2.5  # not the colour camera's
