"""The mean-pose baseline: every test frame predicted as the training split's mean pose.

The number any pose regressor must beat (the demo's and ``hgloc eval --baseline``'s); the
mean pose also scores validation (:mod:`hgloc.training.validation`).
"""

from __future__ import annotations

import torch

from hgloc.data.shards import ShardDataset
from hgloc.geometry import canonical_quaternion
from hgloc.metrics import pose_errors, summarize

__all__ = ["mean_pose", "mean_pose_baseline"]


def mean_pose(q: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Return the mean pose ``(q (4,), t (3,))`` float32 of poses ``q (N, 4)``, ``t (N, 3)``.

    The mean orientation is the quaternion average of Markley et al. (kornia's
    ``average_quaternions``, sign-invariant); the mean position is the centroid.

    Args:
        q: the orientations ``(N, 4)``, unit ``(w, x, y, z)`` quaternions (either sign).
        t: the positions ``(N, 3)``, camera centres in metres.
    """
    from kornia.geometry.quaternion import Quaternion, average_quaternions

    q_mean = (
        canonical_quaternion(average_quaternions(Quaternion(q.double())).data).float().reshape(4)
    )
    return q_mean, t.double().mean(0).float()


def mean_pose_baseline(data, scene: str) -> dict:
    """Return the summary of predicting the training split's mean pose for every test frame.

    The mean orientation is the quaternion average of Markley et al. (kornia's
    ``average_quaternions``); the mean position is the centroid of the camera centres.

    Args:
        data: the prepared dataset folder (``hgloc prepare``'s output) holding ``scene``.
        scene: the scene's name, a folder of ``data`` with its ``train`` and ``test`` splits.

    Returns:
        :func:`hgloc.metrics.summarize`'s summary of the test frames' errors, with
        ``scene``, ``model`` (``"mean-pose"``) and ``paper`` (None) added.
    """
    q_mean, t_mean = mean_pose(*ShardDataset(data, scene, "train").poses())
    q_test, t_test = ShardDataset(data, scene, "test").poses()
    t_err, r_err = pose_errors(q_mean.expand_as(q_test), t_mean.expand_as(t_test), q_test, t_test)
    return {"scene": scene, "model": "mean-pose", **summarize(t_err, r_err), "paper": None}
