"""Pose conventions and rotation arithmetic for hgloc, built on :mod:`kornia.geometry`.

Conventions (see ``docs/conventions.md``):

- A pose is **camera-to-world** (``world_from_cam``): ``t`` is the camera centre in world
  coordinates (metres) and ``q`` rotates camera axes into world axes, so a point ``x_cam``
  maps to ``R(q) @ x_cam + t``. 7-Scenes ``frame-XXXXXX.pose.txt`` files hold this 4x4 matrix.
- Quaternions are ``(w, x, y, z)`` (Hamilton, real part first, kornia's order), unit norm,
  with the canonical sign ``w >= 0``. scipy uses ``(x, y, z, w)``: convert with
  :func:`quaternion_xyzw_to_wxyz` / :func:`quaternion_wxyz_to_xyzw` at that boundary.
- Every function takes tensors with any leading dimensions ``(*, ...)`` on any device and is
  differentiable. numpy arrays are converted to tensors.

Dtypes: float32 and float64 are computed in their own precision; float16 and bfloat16 are
computed in float32 and the result is returned in the input's dtype. Several inputs of
different dtypes are promoted with :func:`torch.promote_types` first (float32 with float64
gives float64); integer inputs count as the default dtype.

Degenerate quaternions: a quaternion is **invalid** (it names no rotation) when none of its
components reaches the smallest normal number of its dtype, ``torch.finfo(dtype).tiny``
(1.2e-38 for float32 and bfloat16, 2.2e-308 for float64, 6.1e-5 for float16): it is zero,
or so close to zero that its direction is rounding noise. Any other finite quaternion is
normalised exactly, however large or small (norms are taken after dividing by the largest
absolute component, so ``(1e20, 1e20, 0, 0)`` in float32 neither overflows nor becomes 0).
What an invalid quaternion gives depends on the function:

- per-element *measurements* (:func:`rotation_error_deg`, and ``hgloc.metrics.pose_errors``)
  return NaN for that element, so one bad prediction does not stop a batch but can never
  pass for a good one;
- *conversions* that would otherwise invent a rotation (:func:`normalize_quaternion`,
  :func:`canonical_quaternion`, :func:`pose_to_matrix`, :func:`compose_poses`,
  :func:`invert_pose`, :func:`relative_pose`) raise :class:`ValueError` naming the first
  invalid element. (This check reads one boolean back from the device.)

Non-finite components (NaN, inf) are not checked by these functions: they propagate as NaN.
Pose matrices are checked by :func:`check_pose_matrix` (also used by the 7-Scenes reader).
"""

from __future__ import annotations

import functools
import math

import torch
from kornia.geometry.conversions import (
    quaternion_to_rotation_matrix,
    rotation_matrix_to_quaternion,
)
from kornia.geometry.quaternion import Quaternion

from hgloc.core.shapes import check_shape

__all__ = [
    "LAST_ROW_TOLERANCE",
    "ROTATION_TOLERANCE",
    "as_tensor",
    "canonical_quaternion",
    "check_pose_matrix",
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

#: Largest accepted ``max |T[3] - (0, 0, 0, 1)|`` for the last row of a 4x4 pose matrix.
#: Real 7-Scenes files write it exactly; anything else would rescale the homogeneous point.
#: 1e-5 leaves room for finite-difference steps (``torch.autograd.gradcheck`` uses 1e-6).
LAST_ROW_TOLERANCE = 1e-5

_LOW_PRECISION = (torch.float16, torch.bfloat16)


def as_tensor(x, dtype: torch.dtype | None = None) -> torch.Tensor:
    """Return ``x`` as a floating-point tensor (numpy arrays and lists are converted).

    Args:
        x: a tensor, numpy array, list or number; a tensor is not copied.
        dtype: the dtype to convert to; None keeps a floating dtype and gives integers the
            default dtype (``torch.get_default_dtype()``).
    """
    t = x if isinstance(x, torch.Tensor) else torch.as_tensor(x)
    if dtype is not None:
        return t.to(dtype)
    return t if t.is_floating_point() else t.to(torch.get_default_dtype())


def _inputs(*xs) -> tuple[list[torch.Tensor], torch.dtype]:
    """Return the inputs as tensors in their compute dtype, and the dtype of the result.

    The result dtype is the promotion of the inputs' (floating) dtypes; float16 and bfloat16
    are computed in float32.
    """
    ts = [as_tensor(x) for x in xs]
    out = functools.reduce(torch.promote_types, (t.dtype for t in ts))
    compute = torch.float32 if out in _LOW_PRECISION else out
    return [t.to(compute) for t in ts], out


def _check_last(x: torch.Tensor, shape: tuple[int, ...], name: str) -> None:
    check_shape(x, "*, " + ", ".join(map(str, shape)), name)


def _first_index(mask: torch.Tensor) -> str:
    """Return `` at index (i, j)`` of the first True in ``mask`` (empty for a 0-d mask)."""
    if mask.ndim == 0:
        return ""
    idx = tuple(int(i) for i in mask.nonzero()[0])
    return f" at index {idx[0] if len(idx) == 1 else idx}"


def _unit_quaternion(
    q: torch.Tensor, dtype: torch.dtype, name: str, invalid: str = "raise"
) -> torch.Tensor:
    """Return ``q / ||q||`` (computed scale-safely) for ``q`` ``(*, 4)`` in its compute dtype.

    ``dtype`` is the dtype the caller returns, whose ``tiny`` defines an invalid quaternion.
    ``invalid="raise"`` raises ValueError for one; ``"nan"`` gives NaN rows for them.
    """
    _check_last(q, (4,), name)
    # Dividing by the largest |component| first keeps the squares in [0, 1]: no overflow
    # for huge q, no underflow to 0 for tiny q. q/m / ||q/m|| equals q / ||q|| for any
    # constant m, so m is detached and the gradient is exactly that of q / ||q||.
    m = q.detach().abs().amax(dim=-1, keepdim=True)
    tiny = torch.finfo(dtype).tiny
    bad = m < tiny  # False for NaN: non-finite quaternions propagate as NaN
    if invalid == "raise" and bool(bad.any()):
        raise ValueError(
            f"{name} has (near) zero norm{_first_index(bad[..., 0])}: no component reaches "
            f"{tiny:.3g} (the smallest normal {str(dtype).removeprefix('torch.')}), so it "
            "names no rotation"
        )
    s = q / torch.where(bad, 1.0, m)
    n = torch.linalg.vector_norm(torch.where(bad, 1.0, s), dim=-1, keepdim=True)
    return torch.where(bad, math.nan, s / n)


def normalize_quaternion(q: torch.Tensor, invalid: str = "raise") -> torch.Tensor:
    """Return ``q / ||q||`` for quaternions ``(*, 4)`` (any component order).

    The norm is computed scale-safely (no overflow or underflow for any finite ``q``).
    ``invalid="nan"`` returns NaN rows for (near) zero quaternions instead of raising, and
    never synchronises with the device: the form for network outputs and losses, where a
    diverged model must surface as a non-finite loss, not as an exception mid-step.

    Args:
        q: quaternions ``(*, 4)``, in any component order and of any finite scale.
        invalid: ``"raise"`` (ValueError for a (near) zero quaternion) or ``"nan"`` (a NaN
            row for it).

    Raises:
        ValueError: with ``invalid="raise"``, a quaternion of (near) zero norm (see the
            module docstring).
    """
    (q,), out = _inputs(q)
    return _unit_quaternion(q, out, "quaternion", _invalid(invalid)).to(out)


def _canonical(u: torch.Tensor) -> torch.Tensor:
    return torch.where(u[..., :1] < 0, -u, u)


def canonical_quaternion(q: torch.Tensor, invalid: str = "raise") -> torch.Tensor:
    """Return the unit wxyz quaternion ``(*, 4)`` of the same rotation, with ``w >= 0``.

    ``q`` and ``-q`` are the same rotation; the canonical representative makes regression
    targets unique. The input is normalised first.

    Args:
        q: ``(w, x, y, z)`` quaternions ``(*, 4)``, not necessarily unit.
        invalid: ``"raise"`` or ``"nan"`` for a (near) zero quaternion, as in
            :func:`normalize_quaternion`.

    Raises:
        ValueError: with ``invalid="raise"``, a quaternion of (near) zero norm.
    """
    (q,), out = _inputs(q)
    return _canonical(_unit_quaternion(q, out, "quaternion", _invalid(invalid))).to(out)


def _invalid(mode: str) -> str:
    if mode not in ("raise", "nan"):
        raise ValueError(f"invalid must be 'raise' or 'nan', got {mode!r}")
    return mode


def quaternion_xyzw_to_wxyz(q_xyzw: torch.Tensor) -> torch.Tensor:
    """Reorder scipy-style ``(x, y, z, w)`` quaternions ``(*, 4)`` to hgloc's ``(w, x, y, z)``.

    Args:
        q_xyzw: quaternions ``(*, 4)``, real part last (scipy's ``Rotation.as_quat()``).
    """
    q = as_tensor(q_xyzw)
    _check_last(q, (4,), "quaternion")
    return torch.cat([q[..., 3:], q[..., :3]], dim=-1)


def quaternion_wxyz_to_xyzw(q_wxyz: torch.Tensor) -> torch.Tensor:
    """Reorder hgloc's ``(w, x, y, z)`` quaternions ``(*, 4)`` to scipy-style ``(x, y, z, w)``.

    Args:
        q_wxyz: quaternions ``(*, 4)``, real part first (hgloc's and kornia's order).
    """
    q = as_tensor(q_wxyz)
    _check_last(q, (4,), "quaternion")
    return torch.cat([q[..., 1:], q[..., :1]], dim=-1)


def _rotation_check(R: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    ortho = (R.transpose(-1, -2) @ R - eye).abs().amax(dim=(-2, -1))
    return ortho, torch.linalg.det(R)


def rotation_matrix_check(R: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Return ``(max |R^T R - I|, det R)`` per matrix for ``R`` of shape ``(*, 3, 3)``.

    Args:
        R: the matrices to measure, ``(*, 3, 3)``; a rotation gives ``(0, 1)``.

    Returns:
        Two tensors ``(*,)``: the largest absolute entry of ``R^T R - I``, and the determinant.
    """
    (R,), out = _inputs(R)
    _check_last(R, (3, 3), "rotation matrix")
    ortho, det = _rotation_check(R)
    return ortho.to(out), det.to(out)


def _project(X: torch.Tensor, iterations: int) -> torch.Tensor:
    tol = 4 * torch.finfo(X.dtype).eps
    for _ in range(iterations):
        X_next = 0.5 * (X + torch.linalg.inv(X).transpose(-1, -2))
        done = bool(((X_next - X).abs() <= tol).all())
        X = X_next
        if done:
            break
    return X


def project_to_rotation(R: torch.Tensor, iterations: int = 50) -> torch.Tensor:
    """Return the orthogonal polar factor of each ``(*, 3, 3)`` matrix: the nearest rotation.

    For a matrix with positive determinant the orthogonal polar factor is the rotation
    nearest to it in the Frobenius norm. It is computed with Higham's Newton iteration
    ``X <- (X + X^-T) / 2``, which converges quadratically (3-4 steps for real 7-Scenes
    poses) and, unlike an SVD, has well-defined gradients at exact rotations, whose
    singular values coincide. kornia has no such projection.

    Args:
        R: matrices ``(*, 3, 3)`` with positive determinant (near-rotations).
        iterations: the most Newton steps; the iteration stops earlier once no entry changes
            by more than 4 machine epsilons.
    """
    (X,), out = _inputs(R)
    return _project(X, iterations).to(out)


def check_pose_matrix(T: torch.Tensor, tolerance: float = ROTATION_TOLERANCE) -> None:
    """Check camera-to-world matrices ``(*, 4, 4)`` or ``(*, 3, 4)``; return None or raise.

    The one validation of pose matrices, shared by :func:`matrix_to_pose` and the 7-Scenes
    reader (:func:`hgloc.data.readers.sevenscenes.layout.parse_pose`). A matrix passes when it
    has the right shape, only finite values, a last row (4x4 only) within
    :data:`LAST_ROW_TOLERANCE` of ``0 0 0 1``, and a rotation block with ``max |R^T R - I|``
    and ``|det R - 1|`` at most ``tolerance``. float16/bfloat16 are checked in float32.

    Args:
        T: ``world_from_cam`` matrices ``(*, 4, 4)`` or ``(*, 3, 4)`` (tensor or array).
        tolerance: largest accepted ``max |R^T R - I|`` and ``|det R - 1|`` of the rotation
            block (the default, :data:`ROTATION_TOLERANCE`, accepts real 7-Scenes files).

    Raises:
        ValueError: naming the first failed check (and, for a batch, the index of the first
            failing matrix).
    """
    (T,), _ = _inputs(as_tensor(T).detach())
    if T.ndim < 2 or tuple(T.shape[-2:]) not in ((4, 4), (3, 4)):
        raise ValueError(
            f"pose matrix must have shape (*, 4, 4) or (*, 3, 4), got {tuple(T.shape)}"
        )
    finite = torch.isfinite(T).all(dim=(-2, -1))
    if not bool(finite.all()):
        raise ValueError(
            f"pose matrix contains non-finite values (NaN or inf){_first_index(~finite)}"
        )
    if T.shape[-2] == 4:
        unit_row = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=T.dtype, device=T.device)
        off = (T[..., 3, :] - unit_row).abs().amax(dim=-1)
        bad = off > LAST_ROW_TOLERANCE
        if bool(bad.any()):
            first = bad.flatten().nonzero()[0, 0]
            row = " ".join(f"{float(v):g}" for v in T.reshape(-1, 4, 4)[first, 3])
            raise ValueError(
                f"pose matrix{_first_index(bad)} has last row {row}, not 0 0 0 1 "
                f"(tolerance {LAST_ROW_TOLERANCE:g})"
            )
    ortho, det = _rotation_check(T[..., :3, :3])
    bad = (ortho > tolerance) | ((det - 1).abs() > tolerance)
    if bool(bad.any()):
        first = bad.flatten().nonzero()[0, 0]
        raise ValueError(
            f"pose matrix{_first_index(bad)} is not a rotation within tolerance {tolerance:g}: "
            f"max |R^T R - I| = {float(ortho.flatten()[first]):.3g}, "
            f"det = {float(det.flatten()[first]):.6g}"
        )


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
        ``q`` ``(*, 4)`` unit ``(w, x, y, z)`` with ``w >= 0`` and ``t`` ``(*, 3)`` (camera centre),
        in the dtype of ``T``.

    Raises:
        ValueError: ``T`` fails :func:`check_pose_matrix` (wrong shape, non-finite values,
            a last row other than ``0 0 0 1``, or a rotation block that is not a rotation
            within ``tolerance``).
    """
    (T,), out = _inputs(T)
    check_pose_matrix(T, tolerance)
    R = _project(T[..., :3, :3], 50)
    u = _unit_quaternion(rotation_matrix_to_quaternion(R), out, "quaternion", invalid="nan")
    return _canonical(u).to(out), T[..., :3, 3].to(out)


def _matrix(u: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    batch = torch.broadcast_shapes(u.shape[:-1], t.shape[:-1])
    u, t = u.expand(*batch, 4), t.expand(*batch, 3)
    top = torch.cat([quaternion_to_rotation_matrix(u), t[..., None]], dim=-1)
    bottom = torch.zeros(*top.shape[:-2], 1, 4, dtype=top.dtype, device=top.device)
    bottom[..., 0, 3] = 1
    return torch.cat([top, bottom], dim=-2)


def pose_to_matrix(q: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Return the ``(*, 4, 4)`` camera-to-world matrix of the pose ``(q, t)``.

    The inverse of :func:`matrix_to_pose`. The leading dimensions of ``q`` and ``t``
    broadcast.

    Args:
        q: ``(w, x, y, z)`` quaternions ``(*, 4)`` rotating camera axes into world axes; need
            not be unit (they are normalised).
        t: camera centres ``(*, 3)`` in world coordinates (metres).

    Raises:
        ValueError: a quaternion of (near) zero norm (see the module docstring).
    """
    (q, t), out = _inputs(q, t)
    _check_last(q, (4,), "quaternion")
    _check_last(t, (3,), "translation")
    return _matrix(_unit_quaternion(q, out, "quaternion"), t).to(out)


def _rotate(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate ``v`` ``(*, 3)`` by the unit quaternion ``u`` ``(*, 4)``."""
    return (quaternion_to_rotation_matrix(u) @ v[..., None])[..., 0]


def _compose(u1, t1, u2, t2) -> tuple[torch.Tensor, torch.Tensor]:
    """``T1 @ T2`` of unit quaternions ``u`` and translations ``t`` (compute dtype)."""
    _check_last(t1, (3,), "t1")
    _check_last(t2, (3,), "t2")
    q = (Quaternion(u1) * Quaternion(u2)).data  # unit up to rounding: re-normalised
    return _canonical(_unit_quaternion(q, q.dtype, "q", invalid="nan")), _rotate(u1, t2) + t1


def _invert(u, t) -> tuple[torch.Tensor, torch.Tensor]:
    """The inverse pose of a unit quaternion ``u`` and translation ``t`` (compute dtype)."""
    _check_last(t, (3,), "translation")
    u_inv = Quaternion(u).conj().data
    return u_inv, -_rotate(u_inv, t)


def compose_poses(
    q1: torch.Tensor, t1: torch.Tensor, q2: torch.Tensor, t2: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Return ``T1 @ T2`` as ``(q, t)``: first apply pose 2, then pose 1.

    With ``T1 = a_from_b`` and ``T2 = b_from_c`` the result is ``a_from_c``. Quaternions are
    wxyz ``(*, 4)``, translations ``(*, 3)``; the result's ``q`` is canonical (``w >= 0``).

    Args:
        q1: rotation of pose 1 (``a_from_b``), wxyz ``(*, 4)``, normalised first.
        t1: translation of pose 1, ``(*, 3)``.
        q2: rotation of pose 2 (``b_from_c``), wxyz ``(*, 4)``, normalised first.
        t2: translation of pose 2, ``(*, 3)``.

    Raises:
        ValueError: a quaternion of (near) zero norm (see the module docstring).
    """
    (q1, t1, q2, t2), out = _inputs(q1, t1, q2, t2)
    u1, u2 = _unit_quaternion(q1, out, "q1"), _unit_quaternion(q2, out, "q2")
    return tuple(x.to(out) for x in _compose(u1, t1, u2, t2))


def invert_pose(q: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Return the inverse pose ``(q^-1, -R^T t)``: ``world_from_cam`` becomes ``cam_from_world``.

    Args:
        q: wxyz quaternions ``(*, 4)``, normalised first; the result's is canonical (``w >= 0``).
        t: translations ``(*, 3)``.

    Raises:
        ValueError: a quaternion of (near) zero norm (see the module docstring).
    """
    (q, t), out = _inputs(q, t)
    u_inv, t_inv = _invert(_unit_quaternion(q, out, "quaternion"), t)
    return _canonical(u_inv).to(out), t_inv.to(out)


def relative_pose(
    q1: torch.Tensor, t1: torch.Tensor, q2: torch.Tensor, t2: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Return ``T1^-1 @ T2`` as ``(q, t)``: pose 2 expressed in the frame of pose 1.

    With two camera-to-world poses the result is ``cam1_from_cam2``.

    Args:
        q1: rotation of pose 1, wxyz ``(*, 4)``, normalised first.
        t1: translation of pose 1, ``(*, 3)``.
        q2: rotation of pose 2, wxyz ``(*, 4)``, normalised first.
        t2: translation of pose 2, ``(*, 3)``.

    Raises:
        ValueError: a quaternion of (near) zero norm (see the module docstring).
    """
    (q1, t1, q2, t2), out = _inputs(q1, t1, q2, t2)
    u1, u2 = _unit_quaternion(q1, out, "q1"), _unit_quaternion(q2, out, "q2")
    return tuple(x.to(out) for x in _compose(*_invert(u1, t1), u2, t2))


def _norm(v: torch.Tensor) -> torch.Tensor:
    # Scale-safe: dividing by the (detached) largest |component| keeps the squares from
    # overflowing or underflowing; m * ||v / m|| equals ||v|| for any constant m, so the
    # gradient is unchanged. sqrt has an infinite derivative at 0; zero vectors go through a
    # constant so the gradient there is 0 instead of NaN, without biasing tiny norms.
    m = v.detach().abs().amax(dim=-1)
    scale = torch.where(torch.isfinite(m) & (m > 0), m, 1.0)
    sq = ((v / scale[..., None]) ** 2).sum(dim=-1)
    nonzero = sq > 0
    return torch.where(nonzero, scale * torch.sqrt(torch.where(nonzero, sq, 1.0)), sq)


def safe_norm(v: torch.Tensor) -> torch.Tensor:
    """Return the Euclidean norm over the last dimension, with gradient 0 (not NaN) at 0.

    Computed scale-safely: no overflow for huge or underflow for tiny finite ``v``.

    Args:
        v: vectors ``(*, D)``; the result is ``(*,)``.
    """
    (v,), out = _inputs(v)
    return _norm(v).to(out)


def rotation_error_deg(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Return the angle ``(*,)`` in degrees of the rotation between orientations ``q1``, ``q2``.

    Quaternions are wxyz ``(*, 4)`` and are normalised first. The angle is
    ``2 * atan2(||v||, |w|)`` of the relative quaternion ``q1^-1 * q2 = (w, v)``: it treats
    ``q`` and ``-q`` as the same rotation, lies in ``[0, 180]``, stays accurate for tiny
    angles in float32 (``2 * acos(|<q1, q2>|)`` loses everything below ~0.03 degrees), and
    has finite gradients at 0 and 180 degrees.

    An element where either quaternion has (near) zero norm, or is non-finite, is NaN (not
    0); the gradients of the other elements are unaffected.

    Args:
        q1: one orientation, wxyz ``(*, 4)`` (e.g. the estimate).
        q2: the other, wxyz ``(*, 4)`` (e.g. the ground truth); the error is symmetric.
    """
    (q1, q2), out = _inputs(q1, q2)
    u1 = _unit_quaternion(q1, out, "q1", invalid="nan")
    u2 = _unit_quaternion(q2, out, "q2", invalid="nan")
    r = (Quaternion(u1).conj() * Quaternion(u2)).data
    return torch.rad2deg(2 * torch.atan2(_norm(r[..., 1:]), r[..., 0].abs())).to(out)


def translation_error(t1: torch.Tensor, t2: torch.Tensor) -> torch.Tensor:
    """Return the Euclidean distance ``(*,)`` between translations ``(*, 3)`` (metres).

    The gradient at ``t1 == t2`` is 0 rather than NaN; the norm is scale-safe.

    Args:
        t1: one set of camera centres ``(*, 3)`` (e.g. the estimate), metres.
        t2: the other ``(*, 3)`` (e.g. the ground truth), metres.
    """
    (t1, t2), out = _inputs(t1, t2)
    _check_last(t1, (3,), "t1")
    _check_last(t2, (3,), "t2")
    return _norm(t1 - t2).to(out)
