"""hgloc.geometry against scipy's Rotation (the oracle), with convention pins and gradchecks."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from hgloc.geometry import (
    canonical_quaternion,
    compose_poses,
    invert_pose,
    matrix_to_pose,
    pose_to_matrix,
    project_to_rotation,
    quaternion_wxyz_to_xyzw,
    quaternion_xyzw_to_wxyz,
    relative_pose,
    rotation_error_deg,
    translation_error,
)

N = 10_000


def _rotations(seed: int = 0) -> Rotation:
    """Uniform rotations plus near-identity and near-180-degree cases."""
    rng = np.random.default_rng(seed)
    uniform = Rotation.random(N, random_state=seed)
    axes = rng.normal(size=(2000, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    tiny = Rotation.from_rotvec(axes[:1000] * rng.uniform(0, 1e-4, size=(1000, 1)))
    half = Rotation.from_rotvec(axes[1000:] * (np.pi - rng.uniform(0, 1e-4, size=(1000, 1))))
    return Rotation.concatenate(
        [uniform, tiny, half, Rotation.identity(1), Rotation.from_rotvec([[np.pi, 0, 0]])]
    )


def _matrices(rot: Rotation, seed: int = 1) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (len(rot), 1, 1))
    T[:, :3, :3] = rot.as_matrix()
    T[:, :3, 3] = rng.normal(size=(len(rot), 3))
    return torch.from_numpy(T)


def _scipy_wxyz(rot: Rotation) -> np.ndarray:
    q = quaternion_xyzw_to_wxyz(torch.from_numpy(rot.as_quat())).numpy()
    return np.where(q[:, :1] < 0, -q, q)


def test_matrix_to_pose_matches_scipy():
    rot = _rotations()
    T = _matrices(rot)
    q, t = matrix_to_pose(T)
    q_ref = _scipy_wxyz(rot)
    # Near 180 degrees w ~ 0 and the sign is ambiguous: compare up to sign there.
    dist = np.minimum(np.abs(q.numpy() - q_ref).max(1), np.abs(q.numpy() + q_ref).max(1))
    assert dist.max() < 1e-9
    assert (q[:, 0] >= 0).all()
    np.testing.assert_allclose(t.numpy(), T[:, :3, 3].numpy())


def test_round_trip_float64():
    T = _matrices(_rotations())
    q, t = matrix_to_pose(T)
    assert torch.allclose(pose_to_matrix(q, t), T, atol=1e-12)
    q2, t2 = matrix_to_pose(pose_to_matrix(q, t))
    assert (rotation_error_deg(q, q2) < 1e-6).all()


def test_wxyz_xyzw_convention_pin():
    # 90 degrees about +z: scipy says (0, 0, s, s) in xyzw; hgloc says (s, 0, 0, s) in wxyz.
    rot = Rotation.from_rotvec([[0, 0, np.pi / 2]])
    s = np.sqrt(0.5)
    np.testing.assert_allclose(rot.as_quat()[0], [0, 0, s, s], atol=1e-12)
    T = _matrices(rot)
    q, _ = matrix_to_pose(T)
    np.testing.assert_allclose(q.numpy()[0], [s, 0, 0, s], atol=1e-12)
    np.testing.assert_allclose(quaternion_wxyz_to_xyzw(q).numpy(), rot.as_quat(), atol=1e-12)
    # Misreading the scipy order as wxyz gives a different (wrong) rotation.
    wrong = pose_to_matrix(torch.from_numpy(rot.as_quat()), torch.zeros(1, 3, dtype=torch.float64))
    assert not torch.allclose(wrong[0, :3, :3], T[0, :3, :3], atol=1e-3)


def test_rotation_error_matches_scipy():
    rot_a, rot_b = _rotations(0), _rotations(5)
    qa, qb = torch.from_numpy(_scipy_wxyz(rot_a)), torch.from_numpy(_scipy_wxyz(rot_b))
    ref = np.degrees((rot_a.inv() * rot_b).magnitude())
    np.testing.assert_allclose(rotation_error_deg(qa, qb).numpy(), ref, atol=1e-8)
    # Near-identity and near-180 degree relative rotations.
    delta = _rotations(7)[N : N + 2000]
    small = rot_a[N : N + 2000] * delta
    ref_small = np.degrees(delta.magnitude())
    got = rotation_error_deg(qa[N : N + 2000], torch.from_numpy(_scipy_wxyz(small)))
    np.testing.assert_allclose(got.numpy(), ref_small, atol=1e-7)


def test_rotation_error_sign_invariant_and_range():
    q = torch.from_numpy(_scipy_wxyz(_rotations()))
    q2 = q.roll(1, dims=0)
    e = rotation_error_deg(q, q2)
    assert torch.allclose(e, rotation_error_deg(-q, q2), atol=1e-10)
    assert torch.allclose(e, rotation_error_deg(q, -q2), atol=1e-10)
    assert (e >= 0).all() and (e <= 180 + 1e-9).all()
    assert rotation_error_deg(q, -q).abs().max() < 1e-6


def test_rotation_error_float32_resolves_hundredth_degree():
    rng = np.random.default_rng(3)
    base = Rotation.random(1000, random_state=3)
    axes = rng.normal(size=(1000, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    other = base * Rotation.from_rotvec(axes * np.radians(0.01))
    qa = torch.from_numpy(_scipy_wxyz(base)).float()
    qb = torch.from_numpy(_scipy_wxyz(other)).float()
    e = rotation_error_deg(qa, qb)
    assert e.dtype == torch.float32
    assert (e - 0.01).abs().max() < 1e-3
    # The arccos form this replaces cannot resolve it in float32.
    dot = (qa * qb).sum(-1).abs().clamp(max=1)
    acos = torch.rad2deg(2 * torch.acos(dot))
    assert (acos - 0.01).abs().max() > 1e-3


def test_compose_invert_relative_match_scipy():
    rot_a, rot_b = _rotations(0)[:2000], _rotations(9)[:2000]
    Ta, Tb = _matrices(rot_a, 1), _matrices(rot_b, 2)
    qa, ta = matrix_to_pose(Ta)
    qb, tb = matrix_to_pose(Tb)
    qc, tc = compose_poses(qa, ta, qb, tb)
    assert torch.allclose(pose_to_matrix(qc, tc), Ta @ Tb, atol=1e-10)
    ref = _scipy_wxyz(rot_a * rot_b)
    assert (rotation_error_deg(qc, torch.from_numpy(ref)) < 1e-6).all()
    qi, ti = invert_pose(qa, ta)
    assert torch.allclose(pose_to_matrix(qi, ti), torch.linalg.inv(Ta), atol=1e-10)
    qr, tr = relative_pose(qa, ta, qb, tb)
    assert torch.allclose(pose_to_matrix(qr, tr), torch.linalg.inv(Ta) @ Tb, atol=1e-10)


def test_batched_leading_dims(device, dtype):
    T = (
        _matrices(Rotation.random(24, random_state=4))
        .to(device=device, dtype=dtype)
        .reshape(2, 3, 4, 4, 4)
    )
    q, t = matrix_to_pose(T)
    assert q.shape == (2, 3, 4, 4) and t.shape == (2, 3, 4, 3)
    assert q.dtype == dtype and q.device.type == device.type
    assert rotation_error_deg(q, q).shape == (2, 3, 4)
    assert translation_error(t, t[:1]).shape == (2, 3, 4)
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    assert torch.allclose(pose_to_matrix(q, t), T, atol=tol)


def test_accepts_real_7scenes_pose_deviation():
    # Real pose files: R^T R deviates from I by ~2e-4 and det is ~0.9998.
    rot = Rotation.random(1, random_state=11)
    T = _matrices(rot)[0].clone()
    T[:3, :3] *= 0.99993
    T[:3, :3] += 2e-4 * torch.from_numpy(np.random.default_rng(0).normal(size=(3, 3)))
    q, t = matrix_to_pose(T)
    R_proj = project_to_rotation(T[:3, :3])
    assert torch.allclose(pose_to_matrix(q, t)[:3, :3], R_proj, atol=1e-12)
    assert rotation_error_deg(q, torch.from_numpy(_scipy_wxyz(rot))[0]) < 0.1


@pytest.mark.parametrize(
    "bad, match",
    [
        (torch.diag(torch.tensor([2.0, 2.0, 2.0, 1.0])), "not a rotation"),
        (torch.diag(torch.tensor([1.0, 1.0, -1.0, 1.0])), "not a rotation"),
        (torch.full((4, 4), float("nan")), "non-finite"),
        (torch.eye(3), "shape"),
    ],
)
def test_matrix_to_pose_rejects(bad, match):
    with pytest.raises(ValueError, match=match):
        matrix_to_pose(bad)


def test_numpy_inputs():
    T = _matrices(Rotation.random(3, random_state=2)).numpy()
    q, t = matrix_to_pose(T)
    assert isinstance(q, torch.Tensor)
    assert isinstance(rotation_error_deg(q.numpy(), q.numpy()), torch.Tensor)


def test_canonical_quaternion():
    q = torch.tensor([[-0.5, 0.5, 0.5, 0.5], [2.0, 0.0, 0.0, 0.0]])
    c = canonical_quaternion(q)
    assert torch.allclose(c, torch.tensor([[0.5, -0.5, -0.5, -0.5], [1.0, 0.0, 0.0, 0.0]]))


@pytest.mark.parametrize("angle", [0.0, 180.0])
def test_rotation_error_gradient_finite(angle):
    # kornia had NaN gradients at the identity and at 180 degrees in some versions.
    q_ref = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    half = np.radians(angle) / 2
    q = torch.tensor(
        [np.cos(half), np.sin(half), 0.0, 0.0], dtype=torch.float64, requires_grad=True
    )
    e = rotation_error_deg(q, q_ref)
    e.backward()
    assert torch.isfinite(q.grad).all()
    assert abs(e.item() - angle) < 1e-6


def test_matrix_to_pose_gradient_finite_at_identity_and_half_turn():
    for R in (torch.eye(3), torch.diag(torch.tensor([1.0, -1.0, -1.0]))):
        T = torch.eye(4, dtype=torch.float64)
        T[:3, :3] = R
        T.requires_grad_(True)
        q, t = matrix_to_pose(T)
        (q.sum() + t.sum()).backward()
        assert torch.isfinite(T.grad).all()


def test_translation_error_gradient_at_zero():
    t = torch.zeros(3, requires_grad=True)
    translation_error(t, torch.zeros(3)).backward()
    assert torch.isfinite(t.grad).all()


def test_gradcheck_float64():
    g = torch.Generator().manual_seed(0)
    q1 = torch.randn(5, 4, dtype=torch.float64, generator=g, requires_grad=True)
    q2 = torch.randn(5, 4, dtype=torch.float64, generator=g, requires_grad=True)
    t1 = torch.randn(5, 3, dtype=torch.float64, generator=g, requires_grad=True)
    t2 = torch.randn(5, 3, dtype=torch.float64, generator=g, requires_grad=True)
    assert torch.autograd.gradcheck(rotation_error_deg, (q1, q2))
    assert torch.autograd.gradcheck(translation_error, (t1, t2))
    assert torch.autograd.gradcheck(pose_to_matrix, (q1, t1))
    assert torch.autograd.gradcheck(lambda *a: compose_poses(*a), (q1, t1, q2, t2))
    assert torch.autograd.gradcheck(lambda *a: invert_pose(*a), (q1, t1))
    T = pose_to_matrix(q1, t1).detach().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda m: matrix_to_pose(m), (T,))


def test_light_import():
    code = (
        "import sys, hgloc.geometry, hgloc.metrics, hgloc.losses; "
        "bad = [m for m in ('torchvision', 'h5py') if m in sys.modules]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_project_to_rotation_matches_svd():
    rng = np.random.default_rng(12)
    R = Rotation.random(200, random_state=12).as_matrix() + 1e-2 * rng.normal(size=(200, 3, 3))
    U, _, Vt = np.linalg.svd(R)
    ref = U @ Vt  # det > 0 here: the perturbation is far too small to reflect
    got = project_to_rotation(torch.from_numpy(R)).numpy()
    np.testing.assert_allclose(got, ref, atol=1e-12)
