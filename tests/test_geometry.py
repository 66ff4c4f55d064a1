"""hgloc.geometry against scipy's Rotation (the oracle), with convention pins and gradchecks."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from hgloc.geometry import (
    LAST_ROW_TOLERANCE,
    canonical_quaternion,
    check_pose_matrix,
    compose_poses,
    invert_pose,
    matrix_to_pose,
    normalize_quaternion,
    pose_to_matrix,
    project_to_rotation,
    quaternion_wxyz_to_xyzw,
    quaternion_xyzw_to_wxyz,
    relative_pose,
    rotation_error_deg,
    rotation_matrix_check,
    safe_norm,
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
        (torch.diag(torch.tensor([1.0, 1.0, 1.0, 5.0])), "last row 0 0 0 5, not 0 0 0 1"),
        (torch.tensor([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1e-3, 1]]), "last row"),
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


# -- degenerate inputs, scale safety and dtypes --------------------------------------------

IDENTITY = (1.0, 0.0, 0.0, 0.0)


def test_zero_quaternion_gives_nan_rotation_error(device, dtype):
    q = torch.tensor([[0.0, 0, 0, 0], IDENTITY, [0.5, 0.5, 0.5, 0.5]], dtype=dtype, device=device)
    ref = torch.tensor(IDENTITY, dtype=dtype, device=device)
    e = rotation_error_deg(q, ref)
    assert torch.isnan(e[0]) and e[1] == 0 and abs(e[2].item() - 120) < 1e-3
    e2 = rotation_error_deg(ref, q)  # either side
    assert torch.isnan(e2[0]) and torch.isfinite(e2[1:]).all()
    assert torch.isnan(rotation_error_deg(torch.zeros(4, dtype=dtype, device=device), ref))


def test_nan_element_leaves_other_gradients_finite():
    q = torch.tensor([[0.0, 0, 0, 0], [0.9, 0.1, 0.2, 0.3]], dtype=torch.float64)
    q.requires_grad_(True)
    e = rotation_error_deg(q, torch.tensor(IDENTITY, dtype=torch.float64))
    assert torch.isnan(e[0])
    e[1].backward()
    assert torch.isfinite(q.grad).all() and (q.grad[0] == 0).all()


def _raises_zero(fn):
    with pytest.raises(ValueError, match=r"zero norm at index 1.*names no rotation"):
        fn()


def test_zero_quaternion_conversions_raise():
    q = torch.tensor([IDENTITY, (0.0, 0.0, 0.0, 0.0)])
    good = torch.tensor([IDENTITY, IDENTITY])
    t = torch.zeros(2, 3)
    _raises_zero(lambda: normalize_quaternion(q))
    _raises_zero(lambda: canonical_quaternion(q))
    _raises_zero(lambda: pose_to_matrix(q, t))
    _raises_zero(lambda: invert_pose(q, t))
    _raises_zero(lambda: compose_poses(q, t, good, t))
    _raises_zero(lambda: compose_poses(good, t, q, t))
    _raises_zero(lambda: relative_pose(good, t, q, t))
    with pytest.raises(ValueError, match="zero norm: no component"):  # no index when unbatched
        canonical_quaternion(torch.zeros(4))


def test_near_zero_threshold_is_the_dtype_tiny():
    # A subnormal-only quaternion is invalid; anything with a normal component is exact.
    ref = torch.tensor(IDENTITY)
    assert torch.isnan(rotation_error_deg(torch.tensor([1e-39, 1e-39, 0, 0]), ref))
    assert torch.isnan(rotation_error_deg(torch.tensor([1e-5, 0, 0, 0]).half(), ref.half()))
    tiny = torch.tensor([1e-30, 1e-30, 0, 0])
    assert abs(rotation_error_deg(tiny, ref).item() - 90) < 1e-4
    assert torch.allclose(canonical_quaternion(-tiny), torch.tensor([0.5**0.5, 0.5**0.5, 0, 0]))
    assert torch.isfinite(normalize_quaternion(torch.tensor([1e-4, 0, 0, 0]).half())).all()


def test_norms_are_scale_safe():
    ref = torch.tensor(IDENTITY)
    huge = torch.tensor([1e20, 1e20, 0.0, 0.0])  # its squares overflow float32
    assert abs(rotation_error_deg(huge, ref).item() - 90) < 1e-4
    assert torch.allclose(normalize_quaternion(huge), torch.tensor([0.5**0.5, 0.5**0.5, 0, 0]))
    R = pose_to_matrix(huge, torch.zeros(3))[:3, :3]
    assert torch.isfinite(R).all() and torch.allclose(R @ R.T, torch.eye(3), atol=1e-6)
    t = torch.tensor([3e20, 4e20, 0.0])
    assert torch.allclose(translation_error(t, torch.zeros(3)), torch.tensor(5e20))
    assert torch.allclose(safe_norm(torch.tensor([3e-25, 4e-25, 0.0])), torch.tensor(5e-25))


@pytest.mark.parametrize("low", [torch.float16, torch.bfloat16], ids=["float16", "bfloat16"])
def test_low_precision_inputs_compute_in_float32(low, device):
    rot = Rotation.random(8, random_state=21)
    T64 = _matrices(rot).to(device)
    T = T64.to(low)
    q, t = matrix_to_pose(T)
    assert q.dtype == low and t.dtype == low and q.device.type == device.type
    q_ref, _ = matrix_to_pose(T.double())  # the same (rounded) input, in float64
    assert (q.double() - q_ref).abs().max() < 1e-2
    e = rotation_error_deg(q, q_ref.to(low))
    assert e.dtype == low and (e.float() < 2).all()
    M = pose_to_matrix(q, t)
    assert M.dtype == low and (M.double() - T.double()).abs().max() < 2e-2
    assert canonical_quaternion(q).dtype == low and normalize_quaternion(q).dtype == low
    for out in (*compose_poses(q, t, q, t), *invert_pose(q, t), *relative_pose(q, t, q, t)):
        assert out.dtype == low
    assert translation_error(t, t).dtype == low and safe_norm(t).dtype == low
    assert project_to_rotation(T[:, :3, :3]).dtype == low
    ortho, det = rotation_matrix_check(T[:, :3, :3])
    assert ortho.dtype == low and det.dtype == low
    check_pose_matrix(T)


def test_mixed_dtypes_promote():
    q32 = torch.tensor([[0.9, 0.1, 0.2, 0.3]])
    q64, t32 = q32.double(), torch.zeros(1, 3)
    assert rotation_error_deg(q32, q64).dtype == torch.float64
    assert rotation_error_deg(q32.half(), q32).dtype == torch.float32
    assert rotation_error_deg(q32.half(), q32.bfloat16()).dtype == torch.float32
    assert pose_to_matrix(q32, t32.double()).dtype == torch.float64
    assert pose_to_matrix(q64, t32).dtype == torch.float64
    assert all(x.dtype == torch.float64 for x in compose_poses(q32, t32, q64, t32))
    assert all(x.dtype == torch.float64 for x in invert_pose(q32, t32.double()))
    assert translation_error(t32, t32.double()).dtype == torch.float64
    # The float64 side is not rounded to float32.
    q_fine = torch.tensor([1.0, 1e-9, 0, 0], dtype=torch.float64)
    assert rotation_error_deg(torch.tensor(IDENTITY), q_fine).item() > 0


def test_check_pose_matrix():
    T = _matrices(Rotation.random(3, random_state=5))
    check_pose_matrix(T)
    check_pose_matrix(T[:, :3])  # (*, 3, 4): no last row to check
    check_pose_matrix(T.numpy())
    bad = T.clone()
    bad[2, 3, 3] = 1 + 2 * LAST_ROW_TOLERANCE
    with pytest.raises(ValueError, match=r"pose matrix at index 2 has last row 0 0 0 1\.00002"):
        check_pose_matrix(bad)
    bad = T.clone()
    bad[1, :3, :3] *= 1.1
    with pytest.raises(ValueError, match="at index 1 is not a rotation within tolerance 0.01"):
        check_pose_matrix(bad)
    check_pose_matrix(bad, tolerance=0.5)
    bad[0, 0, 3] = float("inf")
    with pytest.raises(ValueError, match="non-finite values .* at index 0"):
        check_pose_matrix(bad)
    # matrix_to_pose raises exactly what check_pose_matrix raises.
    T5 = torch.eye(4)
    T5[3, 3] = 5
    with pytest.raises(ValueError) as a:
        check_pose_matrix(T5)
    with pytest.raises(ValueError) as b:
        matrix_to_pose(T5)
    assert (
        str(a.value)
        == str(b.value)
        == "pose matrix has last row 0 0 0 5, not 0 0 0 1 (tolerance 1e-05)"
    )
