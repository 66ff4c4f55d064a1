"""Pose conventions and rotation arithmetic for hgloc, built on :mod:`kornia.geometry`.

Conventions (see ``docs/conventions.md``):

- A pose is **camera-to-world** (``world_from_cam``): ``t`` is the camera centre in world
  coordinates (metres) and ``q`` rotates camera axes into world axes, so a point ``x_cam``
  maps to ``R(q) @ x_cam + t``. 7-Scenes ``frame-XXXXXX.pose.txt`` files hold this 4x4 matrix.
- Quaternions are ``(w, x, y, z)`` (Hamilton, real part first, kornia's order), unit norm,
  with the canonical sign ``w >= 0``. scipy uses ``(x, y, z, w)``: convert with
  :func:`quaternion_xyzw_to_wxyz` / :func:`quaternion_wxyz_to_xyzw` at that boundary.
- Every function takes tensors with any leading dimensions ``(*, ...)``, float32 or float64,
  on any device, and is differentiable. numpy arrays are converted to tensors.
"""

from __future__ import annotations

import torch
from kornia.geometry.conversions import (
    quaternion_to_rotation_matrix,
    rotation_matrix_to_quaternion,
)
from kornia.geometry.quaternion import Quaternion

__all__ = [
    "ROTATION_TOLERANCE",
    "as_tensor",
    "canonical_quaternion",
    "compose_poses",
    "invert_pose",
    "matrix_to_pose",
    "normalize_quaternion",
    "pose_to_matrix",
    "project_to_rotation",
    "quaternion_wxyz_to_xyzw",
    "quaternion_xyzw_to_wxyz",
    "relative_pose",
    "rotation_error_deg",
    "rotation_matrix_check",
    "safe_norm",
    "translation_error",
]

#: Largest accepted ``max |R^T R - I|`` and ``|det R - 1|`` for an input rotation.
#: Real 7-Scenes pose files deviate by ~2e-4 (determinants ~0.9998); 1e-2 accepts them with
#: a wide margin while rejecting scaled, sheared or reflected matrices.
ROTATION_TOLERANCE = 1e-2


def as_tensor(x, dtype: torch.dtype | None = None) -> torch.Tensor:
    """Return ``x`` as a floating-point tensor (numpy arrays and lists are converted)."""
    t = x if isinstance(x, torch.Tensor) else torch.as_tensor(x)
    if dtype is not None:
        return t.to(dtype)
    return t if t.is_floating_point() else t.to(torch.get_default_dtype())


def _check_last(x: torch.Tensor, shape: tuple[int, ...], name: str) -> None:
    if tuple(x.shape[-len(shape) :]) != shape or x.ndim < len(shape):
        want = "(*, " + ", ".join(map(str, shape)) + ")"
        raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")


def _check_finite(x: torch.Tensor, name: str) -> None:
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name} contains non-finite values (NaN or inf)")


def normalize_quaternion(q: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Return ``q / ||q||`` for quaternions ``(*, 4)`` (any component order)."""
    q = as_tensor(q)
    _check_last(q, (4,), "quaternion")
    return q / q.norm(dim=-1, keepdim=True).clamp_min(eps)


def canonical_quaternion(q: torch.Tensor) -> torch.Tensor:
    """Return the unit ``(w, x, y, z)`` quaternion ``(*, 4)`` of the same rotation with ``w >= 0``.

    ``q`` and ``-q`` are the same rotation; the canonical representative makes regression
    targets unique. The input is normalised first.
    """
    q = normalize_quaternion(q)
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_xyzw_to_wxyz(q_xyzw: torch.Tensor) -> torch.Tensor:
    """Reorder scipy-style ``(x, y, z, w)`` quaternions ``(*, 4)`` to hgloc's ``(w, x, y, z)``."""
    q = as_tensor(q_xyzw)
    _check_last(q, (4,), "quaternion")
    return torch.cat([q[..., 3:], q[..., :3]], dim=-1)


def quaternion_wxyz_to_xyzw(q_wxyz: torch.Tensor) -> torch.Tensor:
    """Reorder hgloc's ``(w, x, y, z)`` quaternions ``(*, 4)`` to scipy-style ``(x, y, z, w)``."""
    q = as_tensor(q_wxyz)
    _check_last(q, (4,), "quaternion")
    return torch.cat([q[..., 1:], q[..., :1]], dim=-1)


def rotation_matrix_check(R: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Return ``(max |R^T R - I|, det R)`` per matrix for ``R`` of shape ``(*, 3, 3)``."""
    R = as_tensor(R)
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    ortho = (R.transpose(-1, -2) @ R - eye).abs().amax(dim=(-2, -1))
    return ortho, torch.linalg.det(R)


def project_to_rotation(R: torch.Tensor, iterations: int = 50) -> torch.Tensor:
    """Return the orthogonal polar factor of each ``(*, 3, 3)`` matrix: the nearest rotation.

    For a matrix with positive determinant the orthogonal polar factor is the rotation
    nearest to it in the Frobenius norm. It is computed with Higham's Newton iteration
    ``X <- (X + X^-T) / 2``, which converges quadratically (3-4 steps for real 7-Scenes
    poses) and, unlike an SVD, has well-defined gradients at exact rotations, whose
    singular values coincide. kornia has no such projection.
    """
    X = as_tensor(R)
    tol = 4 * torch.finfo(X.dtype).eps
    for _ in range(iterations):
        X_next = 0.5 * (X + torch.linalg.inv(X).transpose(-1, -2))
        done = bool(((X_next - X).abs() <= tol).all())
        X = X_next
        if done:
            break
    return X


def matrix_to_pose(
    T: torch.Tensor, tolerance: float = ROTATION_TOLERANCE
) -> tuple[torch.Tensor, torch.Tensor]:
    """Return ``(q, t)`` of camera-to-world matrices.

    Args:
        T: ``world_from_cam`` matrices ``(*, 4, 4)`` (or ``(*, 3, 4)``), as in 7-Scenes pose
            files. The rotation block is projected onto the nearest rotation first, so real,
            slightly non-orthonormal poses are accepted.
        tolerance: largest accepted ``max |R^T R - I|`` and ``|det R - 1|``.

    Returns:
        ``q`` ``(*, 4)`` unit ``(w, x, y, z)`` with ``w >= 0`` and ``t`` ``(*, 3)`` (camera centre).

    Raises:
        ValueError: wrong shape, non-finite values, or a rotation block that is not a
            rotation within ``tolerance``.
    """
    T = as_tensor(T)
    if T.ndim < 2 or tuple(T.shape[-2:]) not in ((4, 4), (3, 4)):
        raise ValueError(
            f"pose matrix must have shape (*, 4, 4) or (*, 3, 4), got {tuple(T.shape)}"
        )
    _check_finite(T, "pose matrix")
    R = T[..., :3, :3]
    ortho, det = rotation_matrix_check(R)
    bad = (ortho > tolerance) | ((det - 1).abs() > tolerance)
    if bool(bad.any()):
        first = bad.flatten().nonzero()[0, 0]
        raise ValueError(
            f"pose matrix is not a rotation within tolerance {tolerance:g}: "
            f"max |R^T R - I| = {float(ortho.flatten()[first]):.3g}, "
            f"det = {float(det.flatten()[first]):.6g}"
        )
    q = canonical_quaternion(rotation_matrix_to_quaternion(project_to_rotation(R)))
    return q, T[..., :3, 3]


def pose_to_matrix(q: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Return the ``(*, 4, 4)`` camera-to-world matrix of ``q`` ``(*, 4)`` wxyz and ``t`` ``(*, 3)``.

    ``q`` need not be unit (it is normalised). The inverse of :func:`matrix_to_pose`.
    """
    q, t = as_tensor(q), as_tensor(t)
    _check_last(q, (4,), "quaternion")
    _check_last(t, (3,), "translation")
    batch = torch.broadcast_shapes(q.shape[:-1], t.shape[:-1])
    q, t = q.expand(*batch, 4), t.expand(*batch, 3)
    R = quaternion_to_rotation_matrix(normalize_quaternion(q))
    top = torch.cat([R, t[..., None]], dim=-1)
    bottom = torch.zeros(*top.shape[:-2], 1, 4, dtype=top.dtype, device=top.device)
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], dim=-2)


def _quat(q: torch.Tensor) -> Quaternion:
    return Quaternion(normalize_quaternion(q))


def _rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    return (quaternion_to_rotation_matrix(normalize_quaternion(q)) @ v[..., None])[..., 0]


def compose_poses(
    q1: torch.Tensor, t1: torch.Tensor, q2: torch.Tensor, t2: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Return ``T1 @ T2`` as ``(q, t)``: first apply pose 2, then pose 1.

    With ``T1 = a_from_b`` and ``T2 = b_from_c`` the result is ``a_from_c``. Quaternions are
    wxyz ``(*, 4)``, translations ``(*, 3)``; the result's ``q`` is canonical (``w >= 0``).
    """
    q1, t1, q2, t2 = map(as_tensor, (q1, t1, q2, t2))
    q = (_quat(q1) * _quat(q2)).data
    return canonical_quaternion(q), _rotate(q1, t2) + t1


def invert_pose(q: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Return the inverse pose ``(q^-1, -R^T t)``: ``world_from_cam`` becomes ``cam_from_world``."""
    q, t = as_tensor(q), as_tensor(t)
    q_inv = _quat(q).conj().data
    return canonical_quaternion(q_inv), -_rotate(q_inv, t)


def relative_pose(
    q1: torch.Tensor, t1: torch.Tensor, q2: torch.Tensor, t2: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Return ``T1^-1 @ T2`` as ``(q, t)``: pose 2 expressed in the frame of pose 1."""
    qi, ti = invert_pose(q1, t1)
    return compose_poses(qi, ti, q2, t2)


def safe_norm(v: torch.Tensor) -> torch.Tensor:
    """Return the Euclidean norm over the last dimension, with gradient 0 (not NaN) at 0."""
    # sqrt has an infinite derivative at 0; route zero vectors through a constant so the
    # gradient there is 0 instead of NaN, without biasing tiny non-zero norms.
    sq = (v * v).sum(dim=-1)
    nonzero = sq > 0
    return torch.where(nonzero, torch.sqrt(torch.where(nonzero, sq, torch.ones_like(sq))), sq)


def rotation_error_deg(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Return the angle in degrees ``(*,)`` of the rotation between orientations ``q1`` and ``q2``.

    Quaternions are wxyz ``(*, 4)`` and are normalised first. The angle is
    ``2 * atan2(||v||, |w|)`` of the relative quaternion ``q1^-1 * q2 = (w, v)``: it treats
    ``q`` and ``-q`` as the same rotation, lies in ``[0, 180]``, stays accurate for tiny
    angles in float32 (``2 * acos(|<q1, q2>|)`` loses everything below ~0.03 degrees), and
    has finite gradients at 0 and 180 degrees.
    """
    q1, q2 = as_tensor(q1), as_tensor(q2)
    _check_last(q1, (4,), "q1")
    _check_last(q2, (4,), "q2")
    r = (_quat(q1).conj() * _quat(q2)).data
    return torch.rad2deg(2 * torch.atan2(safe_norm(r[..., 1:]), r[..., 0].abs()))


def translation_error(t1: torch.Tensor, t2: torch.Tensor) -> torch.Tensor:
    """Return the Euclidean distance ``(*,)`` between translations ``(*, 3)`` (metres).

    The gradient at ``t1 == t2`` is 0 rather than NaN.
    """
    t1, t2 = as_tensor(t1), as_tensor(t2)
    _check_last(t1, (3,), "t1")
    _check_last(t2, (3,), "t2")
    return safe_norm(t1 - t2)
