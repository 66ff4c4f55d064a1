"""The settings of a refinement and what one query gives.

:class:`RefineConfig` holds the settings, :class:`RefineResult` the outcome of one query.

Poses are in the labels' convention throughout (``docs/conventions.md``): ``q`` ``(4,)`` wxyz
unit quaternion with ``w >= 0`` and ``t`` ``(3,)`` metres of ``world_from_label``, the pose of
the camera the dataset's labels describe (7-Scenes' original poses: the depth camera; see
:attr:`hgloc.refine.references.ReferenceSet.label_from_color`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

__all__ = ["REASONS", "RETRIEVALS", "RefineConfig", "RefineResult"]

#: How references are chosen (:mod:`hgloc.refine.retrieval`).
RETRIEVALS = ("distance", "frustum")
#: Every :attr:`RefineResult.reason`; only ``"accepted"`` keeps the refined pose.
REASONS = ("accepted", "no reference", "too few matches", "too few inliers", "moved too far")


@dataclass(frozen=True)
class RefineConfig:
    """How a coarse pose is refined (:class:`hgloc.refine.refiner.Refiner`).

    The defaults are the ones measured in ``docs/refinement.md`` (``benchmarks/refine.py``).

    Attributes:
        references: K, the training frames matched against each query.
        retrieval: how the candidates (frames with lifted points in the coarse view) are
            ranked: ``"distance"`` (camera centre distance plus viewing angle,
            :func:`hgloc.refine.retrieval.distance_scores`; the default: more inliers than
            ``"frustum"`` on the synthetic room, the same on genuine frames) or ``"frustum"``
            (the share of a frame's lifted points the coarse camera sees,
            :func:`hgloc.refine.retrieval.frustum_scores`).
        ratio: Lowe's ratio of the mutual-nearest-neighbour matcher (smaller is stricter).
        min_inliers: fewest PnP inliers for a refined pose to be kept.
        max_move_m: largest translation from the coarse pose a kept pose may have, metres.
        max_move_deg: largest rotation from the coarse pose a kept pose may have, degrees.
        max_error_px: RANSAC reprojection threshold, pixels at the reference set's image size.
        seed: RANSAC seed; the same inputs give the same pose.
    """

    references: int = 3
    retrieval: str = "distance"
    ratio: float = 0.9
    min_inliers: int = 30
    max_move_m: float = 1.0
    max_move_deg: float = 30.0
    max_error_px: float = 4.0
    seed: int = 0

    def __post_init__(self):
        """Check the settings.

        Raises:
            ValueError: a setting out of its range, naming it.
        """
        if self.references < 1:
            raise ValueError(f"references must be >= 1, got {self.references}")
        if self.retrieval not in RETRIEVALS:
            raise ValueError(f"retrieval must be one of {RETRIEVALS}, got {self.retrieval!r}")
        if not 0 < self.ratio <= 1:
            raise ValueError(f"ratio must be in (0, 1], got {self.ratio}")
        if self.min_inliers < 4:
            raise ValueError(
                f"min_inliers must be >= 4 (PnP needs 4 points), got {self.min_inliers}"
            )
        for name in ("max_move_m", "max_move_deg", "max_error_px"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


@dataclass
class RefineResult:
    """The pose one query ends with, and why.

    Attributes:
        q: ``(4,)`` float64 wxyz, ``w >= 0``: the refined pose when ``accepted``, else the
            coarse one (labels' convention, ``world_from_label``).
        t: ``(3,)`` float64 metres, as ``q``.
        accepted: whether the refined pose was kept.
        reason: one of :data:`REASONS`.
        inliers: PnP inliers (0 when no PnP ran).
        matches: 2D-3D correspondences given to PnP (over all references).
        references: indices (into the reference set) of the frames matched.
        moved_m, moved_deg: how far the PnP pose is from the coarse one (NaN without PnP).
    """

    q: torch.Tensor
    t: torch.Tensor
    accepted: bool
    reason: str
    inliers: int = 0
    matches: int = 0
    references: list[int] = field(default_factory=list)
    moved_m: float = float("nan")
    moved_deg: float = float("nan")
