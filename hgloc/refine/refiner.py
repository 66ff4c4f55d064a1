"""Refine a coarse pose against a reference set: retrieve, match, lift, PnP, accept.

:meth:`Refiner.refine` takes one query image and its coarse pose (a network's, or any
method's) in the labels' convention and gives a :class:`~hgloc.refine.config.RefineResult`:

1. the coarse colour camera ``world_from_color = world_from_label @ label_from_color``;
2. the ``references`` training frames nearest to it among those with lifted points in its
   view (:meth:`Refiner.retrieve`, :mod:`hgloc.refine.retrieval`; none: ``"no reference"``);
3. the query's features (:class:`~hgloc.refine.features.FeatureExtractor`) matched to each
   reference's, whose keypoints carry world points (:mod:`hgloc.refine.lifting`); fewer
   than ``min_inliers`` correspondences: ``"too few matches"``;
4. PnP-RANSAC (:func:`hgloc.refine.solver.solve_pnp`), fewer than ``min_inliers`` inliers:
   ``"too few inliers"``;
5. back to the labels' convention,
   ``world_from_label = world_from_color @ inv(label_from_color)``;
   a move from the coarse pose over ``max_move_m`` or ``max_move_deg``: ``"moved too far"``.

Only ``"accepted"`` replaces the coarse pose; every other outcome returns it unchanged.
"""

from __future__ import annotations

import torch

from hgloc.core.errors import DataError
from hgloc.core.shapes import check_shape
from hgloc.geometry import matrix_to_pose, pose_to_matrix, rotation_error_deg, translation_error
from hgloc.refine.config import RefineConfig, RefineResult
from hgloc.refine.references import ReferenceSet
from hgloc.refine.retrieval import distance_scores, frustum_scores, nearest_frames
from hgloc.refine.solver import import_pycolmap, solve_pnp

__all__ = ["Refiner"]


class Refiner:
    """Refine coarse poses of query images against one :class:`ReferenceSet`."""

    def __init__(self, references: ReferenceSet, config: RefineConfig | None = None):
        """Build the refiner; pycolmap is imported now, before any query.

        Args:
            references: the map (:meth:`ReferenceSet.open`).
            config: a :class:`~hgloc.refine.config.RefineConfig`; None takes its defaults.

        Raises:
            HglocError: pycolmap is not installed (``pip install 'hgloc[refine]'``).
        """
        import_pycolmap()  # fail before any query, not at the first PnP
        self.references, self.config = references, config or RefineConfig()

    def retrieve(self, world_from_color: torch.Tensor) -> list[int]:
        """Return the indices of the references for a coarse ``(4, 4)`` colour camera, best first.

        Only frames with some of their lifted points in the coarse camera's view are
        candidates (a positive :func:`~hgloc.refine.retrieval.frustum_scores`); they are
        ranked by :func:`~hgloc.refine.retrieval.distance_scores` (``retrieval="distance"``)
        or by the frustum score itself, ties broken by distance (``"frustum"``).

        Args:
            world_from_color: ``(4, 4)`` coarse camera-to-world pose of the query's colour
                camera.

        Returns:
            At most ``config.references`` indices into the reference set; empty when no
            frame sees any of the coarse view.
        """
        refs, cfg = self.references, self.config
        near = distance_scores(world_from_color, refs.world_from_color)
        seen = frustum_scores(
            world_from_color,
            refs.samples,
            refs.sample_valid,
            refs.K,
            refs.image_size,
            refs.sample_depth,
        )
        if cfg.retrieval == "distance":
            candidates = torch.nonzero(seen > 0).flatten()
            return [int(candidates[i]) for i in nearest_frames(near[candidates], cfg.references)]
        return nearest_frames(seen, cfg.references, tiebreak=near, minimum=0.0)

    def _check(self, image: torch.Tensor) -> None:
        check_shape(image, "3, H, W", "image")
        if image.dtype != torch.uint8:
            raise DataError(f"query image must be uint8 RGB, got {image.dtype}")
        size = tuple(image.shape[-2:])
        if size != self.references.image_size:
            raise DataError(
                f"query image is {size[0]}x{size[1]} (HxW), the references' intrinsics are for "
                f"{self.references.image_size[0]}x{self.references.image_size[1]}: rescale it as "
                "prepare does (smaller side to the shards' size)"
            )

    def refine(self, image: torch.Tensor, q, t) -> RefineResult:
        """Return the refined pose of one query, or its coarse pose with the reason.

        Args:
            image: ``(3, H, W)`` uint8 RGB at the references' ``image_size``.
            q: ``(4,)`` wxyz coarse rotation (``world_from_label``).
            t: ``(3,)`` coarse camera centre, metres.

        Raises:
            DataError: ``image`` of another size than the references' (both named), or not uint8.
        """
        self._check(image)
        return self._refine(self.references.extractor.extract(image), q, t)

    def refine_many(self, images, q, t) -> list[RefineResult]:
        """Return :meth:`refine` of each query image with its coarse pose, in order.

        Args:
            images: ``(B, 3, H, W)`` uint8 RGB (or a sequence of ``(3, H, W)``) at the
                references' ``image_size``.
            q: ``(B, 4)`` wxyz coarse rotations (``world_from_label``).
            t: ``(B, 3)`` coarse camera centres, metres.
        """
        return [self.refine(images[i], q[i], t[i]) for i in range(len(images))]

    def _refine(self, query: dict, q, t) -> RefineResult:
        refs, cfg = self.references, self.config
        q0 = torch.as_tensor(q, dtype=torch.float64).reshape(4)
        t0 = torch.as_tensor(t, dtype=torch.float64).reshape(3)
        q0, t0 = matrix_to_pose(pose_to_matrix(q0, t0))  # canonical sign, unit norm
        coarse = pose_to_matrix(q0, t0) @ refs.label_from_color
        chosen = self.retrieve(coarse)
        keep = RefineResult(q=q0, t=t0, accepted=False, reason="no reference", references=chosen)
        if not chosen:
            return keep
        pts2d, pts3d = [], []
        for i in chosen:
            feats, world = refs.features(i)
            pairs = refs.extractor.match(query, feats, refs.image_size, cfg.ratio)
            pts2d.append(query["keypoints"][pairs[:, 0]].to(torch.float64))
            pts3d.append(world[pairs[:, 1]])
        pts2d, pts3d = torch.cat(pts2d), torch.cat(pts3d)
        keep.matches = len(pts2d)
        if keep.matches < cfg.min_inliers:
            keep.reason = "too few matches"
            return keep
        found = solve_pnp(
            pts2d, pts3d, refs.K, refs.image_size, max_error_px=cfg.max_error_px, seed=cfg.seed
        )
        keep.inliers = int(found[1].sum()) if found is not None else 0
        if keep.inliers < cfg.min_inliers:
            keep.reason = "too few inliers"
            return keep
        world_from_color = torch.linalg.inv(found[0])
        q1, t1 = matrix_to_pose(world_from_color @ torch.linalg.inv(refs.label_from_color))
        keep.moved_m = float(translation_error(t1, t0))
        keep.moved_deg = float(rotation_error_deg(q1, q0))
        if keep.moved_m > cfg.max_move_m or keep.moved_deg > cfg.max_move_deg:
            keep.reason = "moved too far"
            return keep
        keep.q, keep.t, keep.accepted, keep.reason = q1, t1, True, "accepted"
        return keep
