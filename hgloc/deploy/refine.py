"""``hgloc refine``: refine any method's pose estimates against a scene's training RGB-D.

The input is a visual-localization benchmark list (``name qw qx qy qz tx ty tz``, each line
world-to-camera, extra columns ignored: hgloc eval's ``estimates.txt``, another APR's
output, a retrieval result, the published hloc/DSAC* files), in the data's pose set and of
its label camera (7-Scenes' original poses: the depth camera, what ``hgloc eval`` writes).
``--images`` is the folder the names are relative to (a 7-Scenes scene folder for
``seq-03/frame-000844.color.png``). Each image is rescaled as prepare rescales it (smaller
side to the shards' size) and refined by :class:`hgloc.inference.estimator.PoseEstimator`'s
refinement stage, the one eval and localize use; the output is the same format, every
estimate kept (refined where accepted, as given otherwise), so ``hgloc score`` can put the
method before and after side by side.

Everything is checked before any work: the estimates file, every image named (missing ones
are listed), the output (the ownership rule of docs/security.md: written atomically, never
replacing a file hgloc did not write, never an input).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

from hgloc.core.atomic import check_output, ensure_dir
from hgloc.core.devices import DEVICES
from hgloc.core.errors import DataError, HglocError
from hgloc.core.options import check_fields, option
from hgloc.core.ownership import is_recorded, record_outputs
from hgloc.core.progress import as_mode, progress, progress_option
from hgloc.data.augment import resize_smaller_side
from hgloc.data.images import read_image
from hgloc.data.prepare.schema import list_prepared_scenes
from hgloc.data.readers.posefile import read_poses, write_poses
from hgloc.inference.estimator import PoseEstimator
from hgloc.inference.refinement import (
    features_option,
    max_keypoints_option,
    min_inliers_option,
    references_option,
    refinement_summary,
    settings_refiner,
)
from hgloc.reporting.tables import refinement_line

__all__ = ["RefineEstimatesConfig", "refine_estimates", "run_refine"]

#: Names shown when images are missing.
_SHOWN = 5


@dataclass(frozen=True)
class RefineEstimatesConfig:
    """``hgloc refine``: one estimates file refined against one prepared scene."""

    estimates: Path = option(
        positional=True,
        help="pose estimates, world-to-camera visloc lines 'name qw qx qy qz tx ty tz' "
        "(hgloc eval's estimates.txt, any method's)",
    )
    data: Path = option(
        help="folder written by 'hgloc prepare --depth': the scene's training "
        "frames with depth are the map"
    )
    images: Path = option(help="the folder the estimates' image names are relative to")
    output: Path = option(help="where to write the refined estimates (same format)")
    scene: str | None = option(None, help="the scene (default: the data's only scene)")
    pose_source: str | None = option(
        None, help="the pose set the estimates are in (default: the manifest's first)"
    )
    features: str = features_option()
    references: int = references_option()
    max_keypoints: int = max_keypoints_option()
    min_inliers: int = min_inliers_option()
    device: str = option(
        "auto",
        choices=DEVICES,
        help="where the features are computed and matched (PnP runs on the CPU)",
    )
    progress: str = progress_option()

    def __post_init__(self):
        """Make paths of the path fields, resolve ``progress`` and check the refinement's fields.

        Raises:
            ValueError: a field its option refuses, or an unknown progress mode.
        """
        fix = object.__setattr__
        for key in ("estimates", "data", "images", "output"):
            fix(self, key, Path(getattr(self, key)))
        fix(self, "progress", as_mode(self.progress))
        check_fields(self)  # the refinement fields' option(check=...)


def _scene(config: RefineEstimatesConfig) -> str:
    if config.scene:
        return config.scene
    scenes = list_prepared_scenes(config.data)
    if len(scenes) != 1:
        found = ", ".join(scenes) if scenes else "none"
        raise DataError(f"{config.data}: pass --scene (prepared scenes there: {found})")
    return scenes[0]


def _image_paths(config: RefineEstimatesConfig, names: list[str]) -> list[Path]:
    """The image of every estimate, all checked before any work."""
    root = config.images
    if not root.is_dir():
        raise DataError(f"--images {root}: not a folder")
    paths = [root / n for n in names]
    missing = [n for n, p in zip(names, paths) if not p.is_file()]
    if missing:
        shown = ", ".join(missing[:_SHOWN]) + (" ..." if len(missing) > _SHOWN else "")
        raise DataError(
            f"--images {root}: {len(missing)} of {len(names)} images named in "
            f"{config.estimates} are not there ({shown})"
        )
    return paths


def refine_estimates(config: RefineEstimatesConfig) -> tuple[list[dict], dict]:
    """Return the refined estimates (camera-to-world records) and the refinement summary.

    Records are ``{"image": name, "q", "t"}`` in the input's order, refined where accepted.

    Args:
        config: the estimates file, the prepared scene and its images, the refinement's
            settings.

    Raises:
        DataError: a bad estimates file, missing images, an image of another size than the
            scene's, no scene or depth (see :func:`hgloc.inference.refinement.build_refiner`).
    """
    names, q, t = read_poses(config.estimates, "world_to_cam", extra_columns=True)
    if not names:
        raise DataError(f"{config.estimates}: no estimates to refine")
    paths = _image_paths(config, names)
    refiner = settings_refiner(config.data, _scene(config), config.pose_source, config)
    estimator = PoseEstimator(None, refiner=refiner)
    side = min(refiner.references.image_size)
    records, results = [], []
    start = time.perf_counter()
    bar = progress(range(len(names)), mode=config.progress, desc="refine", unit="image")
    for i in bar:
        image = resize_smaller_side(read_image(paths[i]), side)
        est = estimator.refine([image], PoseEstimator.given(q[i : i + 1], t[i : i + 1]))
        results.append(est.refined[0])
        records.append({"image": names[i], "q": est.q[0].tolist(), "t": est.t[0].tolist()})
    summary = refinement_summary(results, time.perf_counter() - start)
    return records, summary


def run_refine(config: RefineEstimatesConfig, *, stderr=None) -> dict:
    """Run ``hgloc refine``: write the refined estimates; return the refinement summary.

    Args:
        config: ``hgloc refine``'s options.
        stderr: where the one line of results goes (default: ``sys.stderr``).

    Raises:
        HglocError: the output is refused (before any work, naming it).
        DataError: bad input, as :func:`refine_estimates`.
    """
    stderr = sys.stderr if stderr is None else stderr
    out = config.output
    if out.is_dir():
        raise HglocError(f"--output {out} is a directory")
    inputs = [("the estimates", config.estimates)]
    check_output(out, is_recorded, "a file hgloc refine wrote", inputs=inputs)
    ensure_dir(out.parent, "--output folder", create=False)
    records, summary = refine_estimates(config)
    write_poses(out, records, "world_to_cam", "txt")
    record_outputs([out])
    print(f"hgloc refine: {refinement_line(summary)}; wrote {out}", file=stderr, flush=True)
    return summary
