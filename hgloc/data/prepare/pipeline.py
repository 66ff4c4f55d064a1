"""Building shards: decode, rescale, pose conversion, statistics, atomic and resumable writes.

``prepare(PrepareConfig(root=..., out=...))`` turns every scene under ``root`` into ``out/<scene>/<split>-NNNNN.h5``
shards and a ``manifest.json`` written last (schema: :mod:`hgloc.data.prepare.schema`,
``docs/data-format.md``). The scenes come from a reader per dataset (a
:class:`~hgloc.data.readers.base.SceneSource`, see :mod:`hgloc.data.readers.sevenscenes`). Shards are
written under a temporary name and renamed into place, each carrying a fingerprint of its
inputs and options; a rerun reuses every shard whose fingerprint still matches, so an
interrupted run followed by a rerun gives the same files as one clean run, and an unchanged
rerun rewrites nothing.

Each scene's output folder is locked (:func:`hgloc.core.locks.folder_lock`) for the whole of its
preparation, so a second run on the same folder fails at once instead of deleting the first
one's files. A full disk ends in :class:`~hgloc.core.errors.DiskFullError` with no temporary
file left and every complete shard intact; files in the way that ``prepare`` did not make
(a foreign ``manifest.json`` or ``train-00000.h5``) are never replaced or deleted.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

from hgloc.core.atomic import ensure_dir
from hgloc.core.errors import DataError
from hgloc.core.locks import folder_lock
from hgloc.data.augment import smaller_side_size
from hgloc.data.images import decode_color
from hgloc.data.prepare.config import (
    COMPRESSIONS,
    DEPTH_CAMERAS,
    INFO_CAMERA,
    MAX_IMAGE_SIZE,
    ON_ERROR,
    PrepareConfig,
)
from hgloc.data.prepare.posesets import PoseSets, check_pose_sources
from hgloc.data.prepare.scene_job import SceneJob, Settings
from hgloc.data.prepare.workers import ShardOptions
from hgloc.data.readers.access import check_scene_name
from hgloc.data.readers.base import SceneSource
from hgloc.data.readers.formats import (
    FORMATS,
    check_options,
    detect_format,
    find_format,
    open_sources,
)
from hgloc.data.readers.registry import Selection
from hgloc.data.readers.synthmark import is_synthetic
from hgloc.data.readers.twelvescenes.layout import INFO_FILE, color_from_depth

__all__ = ["prepare"]


def prepare(config: PrepareConfig) -> list[Path]:
    """Prepare shards of the scenes of a dataset and return the paths of their manifests.

    The fields of ``config`` (:class:`~hgloc.data.prepare.config.PrepareConfig`, the flags of
    ``hgloc prepare``):

        root: 7-Scenes: a folder of scene folders (``chess/seq-01/...``) or of official
            archives (``chess.zip`` holding ``chess/seq-01.zip``), or one scene folder.
            Cambridge Landmarks: likewise with ``KingsCollege/`` or ``KingsCollege.zip``.
            COLMAP: the project (``sparse/0``, ``images/``) or the model folder. A pose list:
            the folder of ``poses.txt`` and ``images/`` (or None with ``poses``).
        out: output folder; scene ``s`` goes to ``out/s/``.
        scenes: names (a list or ``"a,b"``) to prepare; ``None`` prepares every scene found.
            For ``colmap`` and ``poses``: the one scene's name.
        format: ``7scenes``, ``cambridge``, ``colmap`` or ``poses``; None detects it
            (:func:`hgloc.data.readers.formats.detect_format`).
        poses, images: the pose list and the image folder (``colmap``: the image folder).
        test_list, test_glob: the test images of ``colmap`` and ``poses`` (one is required:
            there is no default split).
        scale: metres per unit of the translations (``colmap``, ``poses``).
        workers: decoding processes; ``None`` uses every core, ``0`` or ``1`` decodes in-process.
        frames_per_shard: most frames per ``.h5`` file.
        compression: ``none``, ``lzf`` or ``gzip`` for the image (and depth) datasets.
        on_error: ``fail`` raises :class:`DataError` on the first bad frame (no manifest is
            left claiming completeness); ``skip`` leaves bad frames out and lists them under
            the manifest's ``skipped``.
        depth: also store depth maps ``(N, H, W)`` uint16 mm registered to the colour camera
            at the stored size (7-Scenes and 12-Scenes; :mod:`hgloc.data.prepare.depth`).
        depth_camera: with ``depth``: ``kinect`` (7-Scenes' depth camera, registered),
            ``synth`` (``hgloc synth``'s scenes: depth already in the colour camera) or
            ``12scenes`` (the room's ``info.txt``); None chooses per scene
            (:func:`_depth_camera`: ``synth`` for a scene ``hgloc synth`` wrote, else
            ``12scenes`` for 12-Scenes and ``kinect`` for 7-Scenes). The manifest's
            ``depth.camera`` records the one used.
        pose_source: 7-Scenes: the pose sets to store (``original``, ``dslam``, ``sfm``), the
            first as the shards' ``q``/``t`` (:mod:`hgloc.data.prepare.posesets`); None: the
            dataset's own poses only.
        pgt: the folder of the pGT files (:func:`hgloc.data.readers.pgt.find_pgt_file`).
        image_size: smaller side of the stored images in pixels (the paper's 256; the CPU
            demo and the tests use smaller ones); 8 to :data:`MAX_IMAGE_SIZE`, checked
            against the first frame of each scene before any work.
        progress: a :data:`hgloc.core.progress.PROGRESS_MODES` value: a bar per scene and split.
        allow_upscale: accept an ``image_size`` above the smaller side of a scene's source
            images (upscaling adds no detail; the tests' tiny scenes rely on it).

    Args:
        config: what to prepare and how (its fields above).

    Returns:
        ``out/<scene>/manifest.json`` of each prepared scene, in order.

    Raises:
        DataError: no scene in ``root``, an unknown scene name, an undecided format, a
            ``depth_camera`` that does not fit a scene or a 12-Scenes room whose ``info.txt``
            extrinsics are not the identity (with ``depth``), or bad input (see ``on_error``).
        ValueError: a bad option value, ``image_size`` included, or an option the format
            does not take.
        FolderBusyError: another process is preparing one of the scenes into ``out``.
        DiskFullError: no space left ("no space left on device: PATH ..."); no temporary
            file is left and every shard already complete stays intact.
        HglocError: ``out`` cannot be created (a parent is a regular file, permission
            denied), a file in the way was not made by ``prepare``, or ``colmap`` without
            pycolmap (the message says what to install).
    """
    _check(config)
    ensure_dir(config.out, "output folder", create=False)
    fmt = config.format or detect_format(config.root, config.poses)
    check_options(
        fmt,
        depth=config.depth,
        poses=config.poses,
        images=config.images,
        test_list=config.test_list,
        test_glob=config.test_glob,
        scale=config.scale,
    )
    sources_asked = check_pose_sources(config.pose_source, config.pgt, fmt)
    manifests = []
    with contextlib.ExitStack() as stack:
        sources = open_sources(fmt, _selection(config), stack)
        for src in sources:  # every check before any work
            check_scene_name(src.name)  # out/<scene> is always a child of out
            _check_image_size(
                config.image_size, _first_frame_size(src), src.name, config.allow_upscale
            )
        cameras = [
            _depth_camera(config.depth_camera, src) if config.depth else None for src in sources
        ]
        pose_sets = [
            None if sources_asked is None else PoseSets(sources_asked, config.pgt, src)
            for src in sources
        ]
        for src in sources:  # fail at once if another run holds any of them
            stack.enter_context(_lock(config.out / src.name))
        for src, sets, camera in zip(sources, pose_sets, cameras):
            settings = _settings(config, camera)
            manifests.append(SceneJob(src, config.out / src.name, settings, sets).run())
    return manifests


def _check(config: PrepareConfig) -> None:
    """Reject a bad option value of ``config`` before any work (``ValueError``)."""
    if config.compression not in COMPRESSIONS:
        raise ValueError(f"compression must be one of {COMPRESSIONS}, got {config.compression!r}")
    if config.on_error not in ON_ERROR:
        raise ValueError(f"on_error must be one of {ON_ERROR}, got {config.on_error!r}")
    if config.frames_per_shard < 1:
        raise ValueError(f"frames_per_shard must be >= 1, got {config.frames_per_shard}")
    if config.depth_camera is not None and not config.depth:
        raise ValueError("--depth-camera applies with --depth only")
    if config.depth_camera not in (None, *DEPTH_CAMERAS):
        raise ValueError(
            f"depth_camera must be one of {DEPTH_CAMERAS}, got {config.depth_camera!r}"
        )
    if config.format is not None and config.format not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {config.format!r}")
    _check_image_size(config.image_size)


def _selection(config: PrepareConfig) -> Selection:
    """Return what to read: the reader's :class:`Selection` of ``config``."""
    return Selection(
        root=config.root,
        scenes=None if config.scenes is None else tuple(config.scenes),
        poses=config.poses,
        images=config.images,
        test_list=config.test_list,
        test_glob=config.test_glob,
        scale=config.scale,
    )


def _settings(config: PrepareConfig, depth_camera: str | None = None) -> Settings:
    """Return how to write a scene: the :class:`Settings` (and shard options) of ``config``.

    The shard options take the scene's ``depth_camera`` (:func:`_depth_camera`; None without
    ``depth``).
    """
    camera = depth_camera if config.depth else None
    opts = ShardOptions(
        size=config.image_size,
        compression=config.compression,
        depth=config.depth,
        depth_camera=camera,
    )
    return Settings(opts, config.workers, config.frames_per_shard, config.on_error, config.progress)


def _depth_camera(asked: str | None, src: SceneSource) -> str:
    """Return the depth camera of a scene prepared with depth (:mod:`hgloc.data.prepare.depth`).

    ``asked`` (``--depth-camera``) wins; without it ``synth`` for a scene ``hgloc synth``
    wrote (:func:`~hgloc.data.readers.synthmark.is_synthetic`), else the format's own
    (its descriptor's ``depth_camera``: ``12scenes`` for a 12-Scenes room), else ``kinect``.

    Raises:
        DataError: naming the scene: ``kinect`` for a 12-Scenes room, ``12scenes`` for a
            scene that is not one, or (``12scenes``) a room whose ``info.txt`` extrinsics are
            not the identity (:func:`~hgloc.data.readers.twelvescenes.layout.color_from_depth`).
    """
    fmt = find_format(src.dataset)
    own = fmt.depth_camera if fmt is not None and fmt.depth_camera else "kinect"
    camera = asked or ("synth" if is_synthetic(src.path) else own)
    if own == INFO_CAMERA and camera == "kinect":
        raise DataError(
            f"scene {src.name!r}: --depth-camera kinect is 7-Scenes' Kinect calibration, not "
            f"this {fmt.title} {fmt.unit}'s (its cameras are in "
            f"{src.describe(name=INFO_FILE)}): leave --depth-camera out or pass --depth-camera "
            f"{INFO_CAMERA}"
        )
    if camera == INFO_CAMERA:
        if own != INFO_CAMERA:
            raise DataError(
                f"scene {src.name!r} ({src.path}): --depth-camera {INFO_CAMERA} takes the "
                f"cameras of a 12-Scenes room's {INFO_FILE}, and this is a {src.dataset} scene: "
                "leave --depth-camera out or pass kinect or synth"
            )
        color_from_depth(src.intrinsics, src.describe(name=INFO_FILE))  # refused before work
    return camera


def _lock(out_dir: Path):
    return folder_lock(out_dir, doing="prepared", hint="wait for it or use another --out")


def _check_image_size(size: int, source_size=None, scene: str = "", allow_upscale=True) -> None:
    """Reject an ``image_size`` out of range, or too large for a scene's ``(H, W)`` sources."""
    if not 8 <= size <= MAX_IMAGE_SIZE:
        raise ValueError(
            f"image_size must be 8 to {MAX_IMAGE_SIZE} pixels (the stored smaller side), got {size}"
        )
    if source_size is None:
        return
    h, w = source_size
    if not allow_upscale and size > min(h, w):
        raise ValueError(
            f"image_size {size} is larger than the smaller side of scene {scene!r}'s images "
            f"({w}x{h}, width x height): upscaling adds no detail; use at most {min(h, w)}"
        )
    sh, sw = smaller_side_size(h, w, size)
    if max(sh, sw) > 2 * MAX_IMAGE_SIZE:
        raise ValueError(
            f"image_size {size} would store {sw}x{sh} images from scene {scene!r}'s {w}x{h} "
            f"ones (width x height): at most {2 * MAX_IMAGE_SIZE} pixels per side"
        )


def _first_frame_size(src: SceneSource) -> tuple[int, int] | None:
    """Return ``(H, W)`` of a scene's first frame, or None when it cannot be read.

    When it cannot, the preparation itself then reports the problem, as ``on_error`` says.
    """
    rec = src.first_record()
    if rec is None:
        return None
    try:
        img = decode_color(src.read_color(rec), src.describe(rec, "color"))
    except DataError:
        return None
    return tuple(img.shape[-2:])
