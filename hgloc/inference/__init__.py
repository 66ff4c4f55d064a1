"""From images to poses: the one pose estimator (network, optional refinement), MC dropout.

:class:`~hgloc.inference.estimator.PoseEstimator` is what eval, localize, refine and the
exported model (its :class:`~hgloc.inference.estimator.PoseNetwork`) get their poses from;
:mod:`hgloc.inference.dropout` runs the Monte Carlo dropout passes of ``--samples``.
"""

from hgloc.inference.estimator import Estimate, PoseEstimator, PoseNetwork, valid_poses

__all__ = ["Estimate", "PoseEstimator", "PoseNetwork", "valid_poses"]
