"""The map a query is refined against: training frames with features lifted to 3D.

A :class:`ReferenceSet` holds, for each reference frame ``i``, its keypoints that have a 3D
point (:func:`hgloc.refine.lifting.lift_keypoints`), their descriptors, the points in the
frame's colour camera, and the frame's pose ``world_from_label``. It is built from a
prepared scene's **training split only** (:meth:`ReferenceSet.open`, features cached beside
the shards, :mod:`hgloc.refine.cache`) or from frames in memory
(:meth:`ReferenceSet.from_frames`).

Conventions: ``world_from_label`` is the labels' pose (``q`` wxyz ``w >= 0``, ``t`` metres);
``label_from_color`` ``(4, 4)`` is the colour camera (the one the images and the depth
maps are in) in the label camera's frame (7-Scenes' original poses: the depth camera's,
``inv(COLOR_FROM_DEPTH)``; identity for 12-Scenes, synth scenes and pGT pose sets), so
``world_from_color = world_from_label @ label_from_color``; ``K`` ``(3, 3)`` is the colour
camera's at ``image_size`` ``(H, W)``, pixel centres at integer coordinates.
"""

from __future__ import annotations

import numpy as np
import torch

from hgloc.core.progress import progress
from hgloc.data.prepare.schema import load_manifest
from hgloc.geometry import pose_to_matrix
from hgloc.refine.build import frame_arrays, open_arrays, pack
from hgloc.refine.colmap_refs import colmap_arrays, is_colmap_scene
from hgloc.refine.features import FeatureExtractor
from hgloc.refine.lifting import EDGE_TOLERANCE, to_world

__all__ = ["SAMPLES", "ReferenceSet"]

#: Lifted points per frame kept for retrieval (:func:`hgloc.refine.retrieval.frustum_scores`).
SAMPLES = 64


class ReferenceSet:
    """Reference frames: poses, and keypoints with descriptors and 3D points.

    Build with :meth:`open` or :meth:`from_frames`; the constructor takes packed arrays
    (:mod:`hgloc.refine.cache`'s layout).

    Attributes:
        world_from_label: ``(R, 4, 4)`` float64 reference poses.
        world_from_color: ``(R, 4, 4)`` float64 their colour cameras.
        label_from_color: ``(4, 4)`` float64.
        K: ``(3, 3)`` float64 colour intrinsics at ``image_size``.
        image_size: ``(H, W)`` of the reference (and query) images.
        extractor: the :class:`~hgloc.refine.features.FeatureExtractor` the features came from.
        seq, frame: ``(R,)`` int64 frame numbers; scene: the scene name (or None).
        samples: ``(R, SAMPLES, 3)`` float64 world points, ``sample_valid`` ``(R, SAMPLES)`` bool,
            ``sample_depth`` ``(R, SAMPLES)`` float64 their ``z`` in the frame's colour camera.
        cache_path: the feature cache read or written (:meth:`open`; None otherwise).
        built: whether the features were computed when this set was made (not read from a cache).
        pose_source: the pose set of the labels (:meth:`open`; None otherwise).
    """

    def __init__(
        self,
        arrays: dict,
        q,
        t,
        K,
        image_size,
        extractor: FeatureExtractor,
        label_from_color=None,
        scene: str | None = None,
    ):
        """Build the set from packed feature arrays and the frames' poses.

        Args:
            arrays: the packed arrays of :mod:`hgloc.refine.cache`'s layout (``offsets``,
                ``keypoints``, ``descriptors``, ``points``, ``seq``, ``frame``), one frame
                per pose.
            q: ``(R, 4)`` wxyz quaternions of the frames' ``world_from_label`` poses.
            t: ``(R, 3)`` their camera centres, metres.
            K: ``(3, 3)`` colour intrinsics at ``image_size``.
            image_size: ``(H, W)`` of the reference (and query) images, pixels.
            extractor: the :class:`~hgloc.refine.features.FeatureExtractor` the features
                came from (queries are described with it).
            label_from_color: ``(4, 4)`` colour camera in the label camera's frame; None is
                the identity.
            scene: the scene's name, or None.

        Raises:
            ValueError: the arrays hold another number of frames than there are poses.
        """
        self._arrays = arrays
        self.K = torch.as_tensor(K, dtype=torch.float64)
        self.image_size = tuple(int(v) for v in image_size)
        self.extractor, self.scene = extractor, scene
        eye = torch.eye(4, dtype=torch.float64)
        self.label_from_color = (
            eye
            if label_from_color is None
            else torch.as_tensor(label_from_color, dtype=torch.float64)
        )
        q, t = torch.as_tensor(q, dtype=torch.float64), torch.as_tensor(t, dtype=torch.float64)
        self.world_from_label = pose_to_matrix(q, t).reshape(-1, 4, 4)
        self.world_from_color = self.world_from_label @ self.label_from_color
        self.seq, self.frame = arrays["seq"], arrays["frame"]
        if len(self.seq) != len(self.world_from_label):
            raise ValueError(
                f"{len(self.seq)} frames of features, {len(self.world_from_label)} poses"
            )
        self.samples, self.sample_valid = self._samples()
        self.cache_path, self.built, self.pose_source = None, True, None  # open() sets them

    def __len__(self) -> int:
        """Return ``R``, the number of reference frames."""
        return len(self.world_from_label)

    def keypoint_counts(self) -> np.ndarray:
        """Return ``(R,)`` int64: each frame's keypoints that have a 3D point."""
        return np.diff(self._arrays["offsets"])

    def _samples(self) -> tuple[torch.Tensor, torch.Tensor]:
        R, off = len(self), self._arrays["offsets"]
        samples = torch.zeros((R, SAMPLES, 3), dtype=torch.float64)
        self.sample_depth = torch.zeros((R, SAMPLES), dtype=torch.float64)
        valid = torch.zeros((R, SAMPLES), dtype=torch.bool)
        for i in range(R):
            n = int(off[i + 1] - off[i])
            if n:
                pick = np.linspace(0, n - 1, min(n, SAMPLES)).round().astype(np.int64) + off[i]
                pts = torch.from_numpy(self._arrays["points"][pick].astype(np.float64))
                samples[i, : len(pick)] = to_world(pts, self.world_from_color[i])
                self.sample_depth[i, : len(pick)] = pts[:, 2]
                valid[i, : len(pick)] = True
        return samples, valid

    def features(self, i: int) -> tuple[dict, torch.Tensor]:
        """Return frame ``i``'s ``(features, world points (N, 3) float64)``.

        ``features`` is a :meth:`~hgloc.refine.features.FeatureExtractor.extract` dict
        (descriptors back to float32) of the keypoints that have a 3D point.

        Args:
            i: the frame's index in the set, ``0 <= i < R``.
        """
        lo, hi = (int(v) for v in self._arrays["offsets"][i : i + 2])
        a = self._arrays
        f = {
            "keypoints": torch.from_numpy(a["keypoints"][lo:hi]),
            "descriptors": torch.from_numpy(a["descriptors"][lo:hi].astype(np.float32)),
        }
        pts = torch.from_numpy(a["points"][lo:hi].astype(np.float64))
        return f, to_world(pts, self.world_from_color[i])

    def subset(self, indices) -> ReferenceSet:
        """Return a reference set of the frames ``indices`` only (features not recomputed).

        Args:
            indices: indices of frames of this set, in the order the new set has them.
        """
        idx = [int(i) for i in indices]
        off, a = self._arrays["offsets"], self._arrays
        rows = np.concatenate(
            [np.arange(off[i], off[i + 1]) for i in idx] or [np.zeros(0, np.int64)]
        )
        counts = [int(off[i + 1] - off[i]) for i in idx]
        arrays = {k: a[k][rows] for k in ("keypoints", "descriptors", "points")}
        arrays.update(
            offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            seq=a["seq"][idx],
            frame=a["frame"][idx],
        )
        T = self.world_from_label[idx]
        out = ReferenceSet.__new__(ReferenceSet)
        out.__dict__.update(
            self.__dict__,
            _arrays=arrays,
            seq=arrays["seq"],
            frame=arrays["frame"],
            world_from_label=T,
            world_from_color=T @ self.label_from_color,
        )
        out.samples, out.sample_valid = self.samples[idx], self.sample_valid[idx]
        out.sample_depth = self.sample_depth[idx]
        return out

    @classmethod
    def from_frames(
        cls,
        images,
        depths,
        q,
        t,
        K,
        label_from_color=None,
        *,
        features: str = "sift",
        max_keypoints: int = 1000,
        weights: dict | None = None,
        edge: float = EDGE_TOLERANCE,
        progress_mode="off",
        device="cpu",
    ) -> ReferenceSet:
        """Build a reference set from frames in memory (features computed now, not cached).

        Args:
            images: ``(R, 3, H, W)`` uint8 RGB.
            depths: ``(R, H, W)`` depth registered to the colour camera, metres, ``0`` = none.
            q: ``(R, 4)`` wxyz quaternions of the frames' ``world_from_label`` poses.
            t: ``(R, 3)`` their camera centres, metres.
            K: ``(3, 3)`` colour intrinsics at ``(H, W)``.
            label_from_color: ``(4, 4)`` colour camera in the label camera's frame, or None
                (identity).
            features: the :class:`~hgloc.refine.features.FeatureExtractor`'s ``kind``.
            max_keypoints: most keypoints per frame.
            weights: the ``"disk"`` weight files, ``{"disk": FILE, "lightglue": FILE}``, or
                None for the hub cache's (as :class:`~hgloc.refine.features.FeatureExtractor`).
            edge: :func:`~hgloc.refine.lifting.lift_keypoints`' depth-edge tolerance.
            progress_mode: a :data:`hgloc.core.progress.PROGRESS_MODES` value for the feature
                pass (``"off"`` by default).
            device: where the features are computed and matched (the extractor's).
        """
        extractor = FeatureExtractor(features, max_keypoints, weights, device=device)
        K = torch.as_tensor(K, dtype=torch.float64)
        frames = [
            frame_arrays(extractor, images[i], torch.as_tensor(depths[i]), K, edge)
            for i in progress(range(len(images)), mode=progress_mode, desc="reference features")
        ]
        D = frames[0][1].shape[1] if frames else 128
        arrays = pack(frames, np.arange(len(images)), np.arange(len(images)), D)
        return cls(arrays, q, t, K, images.shape[-2:], extractor, label_from_color)

    @classmethod
    def open(
        cls,
        data_root,
        scene: str,
        features: str = "sift",
        max_keypoints: int = 1000,
        *,
        pose_source: str | None = None,
        weights: dict | None = None,
        edge: float = EDGE_TOLERANCE,
        rebuild: bool = True,
        progress="auto",
        device="cpu",
    ) -> ReferenceSet:
        """Open the training split of a prepared scene with depth (or a COLMAP model) as references.

        Features come from the cache beside the shards (:func:`hgloc.refine.cache.cache_path`)
        when it was built from the same data and settings; otherwise they are computed (one
        pass over the training frames) and the cache (re)written atomically. ``cache_path``
        and ``built`` (whether this call computed the features) are set on the result. A
        COLMAP scene without depth takes its 3D points from its model's ``points3D``
        (:mod:`hgloc.refine.colmap_refs`).

        Args:
            data_root: the ``hgloc prepare`` output folder.
            scene: the scene's name.
            features: the :class:`~hgloc.refine.features.FeatureExtractor`'s ``kind``.
            max_keypoints: most keypoints per frame (a cache is kept per value).
            weights: the ``"disk"`` weight files, ``{"disk": FILE, "lightglue": FILE}``, or
                None for the hub cache's (as :class:`~hgloc.refine.features.FeatureExtractor`).
            pose_source: the pose set of the labels (None: the manifest's first, as
                :class:`~hgloc.data.shards.ShardDataset`).
            edge: :func:`~hgloc.refine.lifting.lift_keypoints`' depth-edge tolerance.
            rebuild: recompute a stale cache; False: a stale cache is a DataError.
            progress: a :data:`hgloc.core.progress.PROGRESS_MODES` value for the feature pass.
            device: where the features are computed and matched (the extractor's); a cache
                built on one device serves any other.

        Raises:
            DataError: no such scene or pose set, no ``train`` split or no frames in it, no
                registered depth (``hgloc prepare --depth``) and no COLMAP model with points3D
                (:func:`hgloc.refine.colmap_refs.colmap_arrays`), a cache file of another scene
                or not a cache, a stale cache with ``rebuild=False``.
            HglocError: a COLMAP scene without pycolmap.
        """
        extractor = FeatureExtractor(features, max_keypoints, weights, device=device)
        args = (data_root, scene, extractor, pose_source, edge, rebuild, progress)
        if is_colmap_scene(load_manifest(data_root, scene)):  # no depth: the model's points3D
            ds, arrays, path, built, camera = colmap_arrays(*args)
        else:
            ds, arrays, path, built = open_arrays(*args)
            camera = ds.camera
        q, t = ds.poses()
        refs = cls(
            arrays, q, t, camera["K"], ds.image_size, extractor, camera["label_from_color"], scene
        )
        refs.cache_path, refs.built, refs.pose_source = path, built, ds.pose_source
        return refs
