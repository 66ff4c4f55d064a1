"""PnP-RANSAC through pycolmap: exact on clean points, robust to outliers, seeded, lazy import."""

from __future__ import annotations

import importlib

import pytest
import torch
from kornia.geometry.camera import project_points

from hgloc.core.errors import HglocError
from hgloc.refine import solver
from hgloc.refine.solver import solve_pnp
from hgloc.views import perturbation

K = torch.tensor([[120.0, 0.0, 80.0], [0.0, 120.0, 60.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _scene(n=120, outliers=30):
    g = torch.Generator().manual_seed(0)
    cam_from_world = perturbation(
        torch.tensor([[0.2, -0.1, 0.3]]), torch.tensor([[0.1, -0.2, 0.05]])
    )[0].double()
    cam = torch.rand(n, 3, generator=g, dtype=torch.float64) * torch.tensor(
        [2.0, 1.5, 2.0]
    ) - torch.tensor([1.0, 0.75, -1.5])
    world = (
        torch.linalg.inv(cam_from_world)
        @ torch.cat([cam, torch.ones(n, 1, dtype=torch.float64)], 1).T
    ).T[:, :3]
    uv = project_points(cam, K[None].expand(n, 3, 3))
    uv[:outliers] = torch.rand(outliers, 2, generator=g, dtype=torch.float64) * torch.tensor(
        [160.0, 120.0]
    )
    return uv, world, cam_from_world


def test_recovers_the_pose_and_flags_the_outliers():
    uv, world, truth = _scene()
    T, inliers = solve_pnp(uv, world, K, (120, 160), max_error_px=2.0, seed=0)
    assert torch.allclose(T, truth, atol=1e-6)
    assert inliers[30:].all() and inliers[:30].sum() <= 3


def test_same_inputs_same_pose():
    uv, world, _ = _scene(outliers=60)
    a = solve_pnp(uv, world, K, (120, 160), seed=7)
    b = solve_pnp(uv, world, K, (120, 160), seed=7)
    assert torch.equal(a[0], b[0]) and (a[1] == b[1]).all()


def test_fewer_than_four_points_give_none():
    uv, world, _ = _scene(n=3, outliers=0)
    assert solve_pnp(uv, world, K, (120, 160)) is None


def test_without_pycolmap_the_error_names_the_extra(monkeypatch):
    real = importlib.import_module

    def no_pycolmap(name, *args):
        if name == "pycolmap":
            raise ImportError("No module named 'pycolmap'")
        return real(name, *args)

    monkeypatch.setattr(solver.importlib, "import_module", no_pycolmap)
    with pytest.raises(HglocError, match=r"hgloc\[refine\]"):
        solve_pnp(*_scene()[:2], K, (120, 160))
