"""Pose refinement against the training frames' own RGB-D (issue 26).

A coarse pose (a network's) picks the training frames that see the same place; kornia
features matched between the query and those frames, lifted to 3D with their registered
depth, give 2D-3D correspondences; pycolmap's PnP-RANSAC solves the pose, which is kept only
when it has enough inliers and moved a bounded amount. A scene prepared from a COLMAP model
has no depth: its model's ``points3D`` give the 2D-3D instead (:mod:`hgloc.refine.colmap_refs`).
``docs/refinement.md`` has the measurements.

```python
from hgloc.refine import ReferenceSet, RefineConfig, Refiner
refs = ReferenceSet.open(data_root, scene)           # training split: --depth or a COLMAP model
res = Refiner(refs, RefineConfig()).refine(image, q, t)
```
"""

from hgloc.refine.config import REASONS, RETRIEVALS, RefineConfig, RefineResult
from hgloc.refine.features import FEATURES, FeatureExtractor, hub_weight_paths, register_features
from hgloc.refine.lifting import lift_keypoints
from hgloc.refine.references import ReferenceSet
from hgloc.refine.refiner import Refiner
from hgloc.refine.solver import solve_pnp

__all__ = [
    "FEATURES",
    "REASONS",
    "RETRIEVALS",
    "FeatureExtractor",
    "RefineConfig",
    "RefineResult",
    "ReferenceSet",
    "Refiner",
    "hub_weight_paths",
    "lift_keypoints",
    "register_features",
    "solve_pnp",
]
