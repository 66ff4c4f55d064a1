"""The pose from 2D-3D correspondences: pycolmap's LO-RANSAC PnP with non-linear refinement.

:func:`solve_pnp` wraps :func:`pycolmap.estimate_and_refine_absolute_pose` with a PINHOLE
camera built from ``(3, 3)`` intrinsics. Keypoints and intrinsics are used as given, in one
pixel convention (hgloc's: pixel centres at integer coordinates; COLMAP's half-pixel shift
cancels out when both use the same one). RANSAC is seeded (``RANSACOptions.random_seed``)
and single-threaded, so the same inputs give the same pose on any CPU.

pycolmap is optional (``pip install hgloc[refine]``) and imported only when a pose is solved.
"""

from __future__ import annotations

import importlib

import numpy as np
import torch

from hgloc.core.errors import HglocError

__all__ = ["import_pycolmap", "solve_pnp"]


def import_pycolmap():
    """Return the pycolmap module, or raise an error saying how to install it.

    Raises:
        HglocError: pycolmap is not installed (``pip install 'hgloc[refine]'``).
    """
    try:
        return importlib.import_module("pycolmap")
    except ImportError as err:
        raise HglocError(
            "pose refinement needs pycolmap (its PnP-RANSAC): pip install 'hgloc[refine]'"
        ) from err


def solve_pnp(
    points2d: torch.Tensor,
    points3d: torch.Tensor,
    K: torch.Tensor,
    size: tuple[int, int],
    *,
    max_error_px: float = 4.0,
    seed: int = 0,
) -> tuple[torch.Tensor, np.ndarray] | None:
    """Return ``(cam_from_world (4, 4) float64, inlier mask (M,) bool)``, or None when PnP fails.

    Args:
        points2d: ``(M, 2)`` query pixels ``(u, v)``.
        points3d: ``(M, 3)`` world points, metres.
        K: ``(3, 3)`` the query camera's intrinsics at ``size``.
        size: ``(H, W)`` of the query image.
        max_error_px: RANSAC inlier threshold (reprojection error, pixels).
        seed: RANSAC's random seed.
    """
    pycolmap = import_pycolmap()
    if len(points2d) < 4:
        return None
    k = K.to(torch.float64)
    camera = pycolmap.Camera(
        model="PINHOLE",
        width=int(size[1]),
        height=int(size[0]),
        params=[float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])],
    )
    options = pycolmap.AbsolutePoseEstimationOptions()
    options.ransac.max_error = float(max_error_px)
    options.ransac.random_seed = int(seed)
    options.ransac.num_threads = 1
    found = pycolmap.estimate_and_refine_absolute_pose(
        np.ascontiguousarray(points2d.numpy(), dtype=np.float64),
        np.ascontiguousarray(points3d.numpy(), dtype=np.float64),
        camera,
        options,
    )
    if found is None:
        return None
    T = torch.eye(4, dtype=torch.float64)
    T[:3] = torch.from_numpy(np.asarray(found["cam_from_world"].matrix(), dtype=np.float64))
    return T, np.asarray(found["inlier_mask"], dtype=bool)
