"""``hgloc prepare``'s settings: :class:`PrepareConfig`, declared once for the CLI and the API.

Light to import (no torch, no h5py): the CLI builds its parser from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hgloc.core.options import names, option
from hgloc.core.progress import as_mode, progress_option
from hgloc.data.readers.formats import FORMATS
from hgloc.paper import IMAGE_SIZE

__all__ = [
    "COMPRESSIONS",
    "DEPTH_CAMERAS",
    "INFO_CAMERA",
    "MAX_IMAGE_SIZE",
    "MAX_WORKERS",
    "ON_ERROR",
    "PrepareConfig",
]

#: ``--compression`` values (HDF5 filters of the image and depth datasets).
COMPRESSIONS = ("none", "lzf", "gzip")
#: ``--depth-camera`` values: the Kinect's own depth camera (7-Scenes: registered to the
#: colour camera), one camera for depth and colour (``hgloc synth``'s scenes), or the
#: cameras of a 12-Scenes room's ``info.txt``; see :mod:`hgloc.data.prepare.depth`.
#: The depth camera whose intrinsics are the scene's own (``SceneSource.intrinsics``, a
#: 12-Scenes room's ``info.txt``); a format names it as its descriptor's ``depth_camera``.
INFO_CAMERA = "12scenes"
DEPTH_CAMERAS = ("kinect", "synth", INFO_CAMERA)
#: ``--on-error`` values: stop at the first bad frame, or leave it out and list it.
ON_ERROR = ("fail", "skip")
#: Largest ``image_size`` (stored smaller side, pixels); the stored longer side may be at
#: most twice this (aspect kept).
MAX_IMAGE_SIZE = 4096
#: Largest ``--workers`` (decoding processes).
MAX_WORKERS = 256


@dataclass(frozen=True, kw_only=True)
class PrepareConfig:
    """Everything ``hgloc prepare`` takes; :func:`hgloc.data.prepare.pipeline.prepare` runs it.

    Paths may be given as strings and ``scenes`` as ``"a,b"``; the fields hold
    :class:`~pathlib.Path` objects and a list. ``progress`` True or False (hgloc 0.1's
    switch) means ``auto`` or ``off``.
    """

    root: Path | None = option(
        None,
        parse=Path,
        help="folder holding scene folders (chess/seq-01/...) or the official archives "
        "(chess.zip, KingsCollege.zip), or a COLMAP project (sparse/0, images/); not needed "
        "for --poses",
    )
    out: Path = option(
        parse=Path, help="output folder: OUT/<scene>/manifest.json and <split>-NNNNN.h5"
    )
    scenes: list[str] | None = option(
        None,
        parse=names,
        help="comma-separated scene names (default: every scene in --root); for colmap and "
        "poses the one scene's name, else the project's or pose file's folder name",
    )
    format: str | None = option(
        None,
        choices=FORMATS,
        help="the dataset in --root; detected from its files when not given (an error names "
        "the candidates when more than one fits)",
    )
    poses: Path | None = option(
        None,
        parse=Path,
        help="--format poses: the pose list, 'name qw qx qy qz tx ty tz' per line, "
        "camera-to-world; ROOT/poses.txt when not given",
    )
    images: Path | None = option(
        None,
        parse=Path,
        help="--format colmap|poses: the folder the image names are relative to; images/ "
        "beside the model or pose list when not given",
    )
    test_list: Path | None = option(
        None,
        parse=Path,
        help="--format colmap|poses: file naming the test images, one a line (the rest train)",
    )
    test_glob: str | None = option(
        None,
        help="--format colmap|poses: pattern choosing the test images, e.g. 'query/*'",
    )
    scale: float | None = option(
        None,
        help="--format colmap|poses: metres per unit of the translations (without it a "
        "COLMAP model's units stay 'model units')",
    )
    workers: int | None = option(
        None, help="decoding processes (default: all cores; 0 = in-process)"
    )
    frames_per_shard: int = option(1000, help="frames per HDF5 shard")
    compression: str = option("none", choices=COMPRESSIONS, help="HDF5 compression of images")
    on_error: str = option(
        "fail",
        choices=ON_ERROR,
        help="stop at a bad frame, or leave it out and list it under 'skipped'",
    )
    depth: bool = option(
        False,
        help="also store depth maps (uint16 mm, 0 = none) registered to the colour camera at "
        "the stored size (7-Scenes and 12-Scenes; docs/data-format.md)",
    )
    depth_camera: str | None = option(
        None,
        choices=DEPTH_CAMERAS,
        help="with --depth: the camera of the depth maps: kinect (7-Scenes' own depth camera, "
        "registered to the colour camera), synth (hgloc synth: one camera for both) or "
        "12scenes (the room's info.txt); default: per scene, synth for a scene hgloc synth "
        "wrote, else 12scenes for 12-Scenes and kinect for 7-Scenes",
    )
    image_size: int = option(
        IMAGE_SIZE, help=f"smaller side of the stored images in pixels (the paper: {IMAGE_SIZE})"
    )
    pose_source: list[str] | None = option(
        None,
        parse=names,
        help="7-Scenes: the pose set(s) to store, comma-separated: original (pose.txt, the "
        "default and the paper's), dslam, sfm (the pGT files of --pgt); the first is the "
        "shards' q/t, each is also poses/<source>/q,t,f",
    )
    pgt: Path | None = option(
        None,
        parse=Path,
        help="--pose-source dslam|sfm: the pgt folder of tsattler/visloc_pseudo_gt_limitations "
        "(PGT/<source>/7scenes/<scene>_<split>.txt), or, for one source, a folder holding "
        "<scene>_train.txt and <scene>_test.txt",
    )
    progress: str = progress_option(no_progress=True)
    allow_upscale: bool = option(
        True,
        cli=False,
        help="accept an image_size above the smaller side of the source images",
    )

    def __post_init__(self):
        """Normalise paths, ``scenes``, ``pose_source`` and ``progress``; check ``workers``.

        Raises:
            ValueError: ``workers`` not an int from 0 to :data:`MAX_WORKERS`, or an unknown
                ``progress`` mode.
        """
        fix = object.__setattr__
        for key in ("root", "out", "poses", "images", "test_list", "pgt"):
            if getattr(self, key) is not None:
                fix(self, key, Path(getattr(self, key)))
        if isinstance(self.scenes, str):
            fix(self, "scenes", names(self.scenes))
        elif self.scenes is not None:
            fix(self, "scenes", list(self.scenes))
        if isinstance(self.pose_source, str):
            fix(self, "pose_source", names(self.pose_source))
        elif self.pose_source is not None:
            fix(self, "pose_source", list(self.pose_source))
        fix(self, "progress", as_mode(self.progress))
        w = self.workers
        if w is not None and (
            isinstance(w, bool) or not isinstance(w, int) or not 0 <= w <= MAX_WORKERS
        ):
            raise ValueError(
                f"--workers must be 0 (decode in-process) to {MAX_WORKERS} processes, got {w!r}"
            )
