"""Building shards: decode, rescale, pose conversion, statistics, atomic and resumable writes.

``prepare(root, out)`` turns every scene under ``root`` into ``out/<scene>/<split>-NNNNN.h5``
shards and a ``manifest.json`` written last (schema: :mod:`hgloc.data.schema`,
``docs/data-format.md``). The scenes come from a reader per dataset (a
:class:`~hgloc.data.scene.SceneSource`, see :mod:`hgloc.data.sevenscenes`). Shards are
written under a temporary name and renamed into place, each carrying a fingerprint of its
inputs and options; a rerun reuses every shard whose fingerprint still matches, so an
interrupted run followed by a rerun gives the same files as one clean run, and an unchanged
rerun rewrites nothing.

Each scene's output folder is locked (:func:`hgloc.utils.folder_lock`) for the whole of its
preparation, so a second run on the same folder fails at once instead of deleting the first
one's files. A full disk ends in :class:`~hgloc.errors.DiskFullError` with no temporary
file left and every complete shard intact; files in the way that ``prepare`` did not make
(a foreign ``manifest.json`` or ``train-00000.h5``) are never replaced or deleted.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import h5py
import numpy as np

from hgloc.data.augment import DEFAULT_IMAGE_SIZE, smaller_side_size
from hgloc.data.formats import FORMATS, Selection, check_options, detect_format, open_sources
from hgloc.data.guard import GuardedFile
from hgloc.data.images import decode_color
from hgloc.data.options import COMPRESSIONS, MAX_IMAGE_SIZE, ON_ERROR, PrepareConfig
from hgloc.data.scene import SPLITS, FrameRecord, Problems, SceneSource
from hgloc.data.schema import (
    MANIFEST_NAME,
    SCHEMA_VERSION,
    SHARD_RE,
    ShardMeta,
    ShardWriter,
    is_manifest,
    is_shard,
    read_shard_summary,
    shard_name,
    shard_poses,
    write_manifest,
)
from hgloc.data.stats import default_beta_from_poses, image_stats
from hgloc.data.workers import Runner, ShardOptions
from hgloc.errors import DataError
from hgloc.utils import (
    atomic_write,
    check_replaceable,
    ensure_dir,
    folder_lock,
    remove_stale_temps,
)
from hgloc.utils import progress as progress_bar

__all__ = [
    "COMPRESSIONS",
    "MAX_IMAGE_SIZE",
    "ON_ERROR",
    "PrepareConfig",
    "prepare",
    "prepare_scene",
    "run_prepare",
]


def run_prepare(config: PrepareConfig) -> list[Path]:
    """Run :func:`prepare` with the settings of ``config`` (what ``hgloc prepare`` does)."""
    kwargs = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    return prepare(kwargs.pop("root"), kwargs.pop("out"), kwargs.pop("scenes"), **kwargs)


def prepare(
    root: str | os.PathLike | None,
    out: str | os.PathLike,
    scenes: Sequence[str] | str | None = None,
    *,
    format: str | None = None,
    poses: str | os.PathLike | None = None,
    images: str | os.PathLike | None = None,
    test_list: str | os.PathLike | None = None,
    test_glob: str | None = None,
    scale: float | None = None,
    workers: int | None = None,
    frames_per_shard: int = 1000,
    compression: str = "none",
    on_error: str = "fail",
    depth: bool = False,
    image_size: int = DEFAULT_IMAGE_SIZE,
    progress: bool = True,
    allow_upscale: bool = True,
) -> list[Path]:
    """Prepare shards of the scenes of a dataset and return the paths of their manifests.

    Args:
        root: 7-Scenes: a folder of scene folders (``chess/seq-01/...``) or of official
            archives (``chess.zip`` holding ``chess/seq-01.zip``), or one scene folder.
            Cambridge Landmarks: likewise with ``KingsCollege/`` or ``KingsCollege.zip``.
            COLMAP: the project (``sparse/0``, ``images/``) or the model folder. A pose list:
            the folder of ``poses.txt`` and ``images/`` (or None with ``poses``).
        out: output folder; scene ``s`` goes to ``out/s/``.
        scenes: names (a list or ``"a,b"``) to prepare; ``None`` prepares every scene found.
            For ``colmap`` and ``poses``: the one scene's name.
        format: ``7scenes``, ``cambridge``, ``colmap`` or ``poses``; None detects it
            (:func:`hgloc.data.formats.detect_format`).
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
        depth: also store depth maps ``(N, H, W)`` uint16 (7-Scenes only).
        image_size: smaller side of the stored images in pixels (the paper's 256; the CPU
            demo and the tests use smaller ones); 8 to :data:`MAX_IMAGE_SIZE`, checked
            against the first frame of each scene before any work.
        progress: show a tqdm bar per scene and split.
        allow_upscale: accept an ``image_size`` above the smaller side of a scene's source
            images (upscaling adds no detail; the tests' tiny scenes rely on it).

    Returns:
        ``out/<scene>/manifest.json`` of each prepared scene, in order.

    Raises:
        DataError: no scene in ``root``, an unknown scene name, an undecided format, or bad
            input (see ``on_error``).
        ValueError: a bad option value, ``image_size`` included, or an option the format
            does not take.
        FolderBusyError: another process is preparing one of the scenes into ``out``.
        DiskFullError: no space left ("no space left on device: PATH ..."); no temporary
            file is left and every shard already complete stays intact.
        HglocError: ``out`` cannot be created (a parent is a regular file, permission
            denied), a file in the way was not made by ``prepare``, or ``colmap`` without
            pycolmap (the message says what to install).
    """
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
    if on_error not in ON_ERROR:
        raise ValueError(f"on_error must be one of {ON_ERROR}, got {on_error!r}")
    if frames_per_shard < 1:
        raise ValueError(f"frames_per_shard must be >= 1, got {frames_per_shard}")
    if format is not None and format not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {format!r}")
    _check_image_size(image_size)
    ensure_dir(out, "output folder", create=False)
    if isinstance(scenes, str):
        scenes = [s.strip() for s in scenes.split(",") if s.strip()]
    fmt = format or detect_format(root, poses)
    check_options(fmt, depth=depth, poses=poses, images=images, test_list=test_list,
                          test_glob=test_glob, scale=scale)  # fmt: skip
    sel = Selection(
        root=None if root is None else Path(root),
        scenes=None if scenes is None else tuple(scenes),
        poses=None if poses is None else Path(poses),
        images=None if images is None else Path(images),
        test_list=None if test_list is None else Path(test_list),
        test_glob=test_glob,
        scale=scale,
    )
    opts = ShardOptions(size=image_size, compression=compression, depth=depth)
    settings = _Settings(opts, workers, frames_per_shard, on_error, progress)
    manifests = []
    with contextlib.ExitStack() as stack:
        sources = open_sources(fmt, sel, stack)
        for src in sources:  # every check before any work
            _check_image_size(image_size, _first_frame_size(src), src.name, allow_upscale)
        for src in sources:  # fail at once if another run holds any of them
            stack.enter_context(_lock(Path(out) / src.name))
        for src in sources:
            manifests.append(_SceneJob(src, Path(out) / src.name, settings).run())
    return manifests


@dataclasses.dataclass(frozen=True)
class _Settings:
    """How a scene is prepared (everything but the scene and the output folder)."""

    opts: ShardOptions
    workers: int | None
    frames_per_shard: int
    on_error: str
    progress: bool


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
    """Return ``(H, W)`` of a scene's first frame, or None when it cannot be read (the
    preparation itself then reports the problem, as ``on_error`` says)."""
    rec = src.first_record()
    if rec is None:
        return None
    try:
        img = decode_color(src.read_color(rec), src.describe(rec, "color"))
    except DataError:
        return None
    return tuple(img.shape[-2:])


def prepare_scene(
    src: SceneSource,
    out_dir: Path,
    *,
    opts: ShardOptions | None = None,
    workers: int | None = None,
    frames_per_shard: int = 1000,
    on_error: str = "fail",
    progress: bool = True,
) -> Path:
    """Prepare one opened scene into ``out_dir`` and return its manifest path (see :func:`prepare`).

    ``out_dir`` is locked for the whole preparation (:func:`hgloc.utils.folder_lock`).
    """
    opts = opts or ShardOptions()
    _check_image_size(opts.size, _first_frame_size(src), src.name)
    with _lock(Path(out_dir)):
        settings = _Settings(opts, workers, frames_per_shard, on_error, progress)
        return _SceneJob(src, Path(out_dir), settings).run()


class _SceneJob:
    """The preparation of one scene into its (locked) output folder."""

    def __init__(self, src: SceneSource, out_dir: Path, settings: _Settings):
        self.src, self.out_dir, self.s = src, out_dir, settings
        self.source_size: tuple[int, int] | None = None  # set by the first frame kept
        self.shards: dict[str, list[dict]] = {split: [] for split in SPLITS}
        self.runner: Runner | None = None
        self.bar = None

    def run(self) -> Path:
        out_dir, s = self.out_dir, self.s
        remove_stale_temps(out_dir)  # what a killed run left; never a live process's file
        problems = Problems(s.on_error)
        plan = {split: self.src.list_split(split, problems) for split in SPLITS}
        # Nothing prepare did not make is ever replaced: check what is in the way before work.
        check_replaceable(out_dir / MANIFEST_NAME, is_manifest, "an hgloc manifest")
        for split in SPLITS:
            for index in range(math.ceil(len(plan[split].records) / s.frames_per_shard)):
                check_replaceable(out_dir / shard_name(split, index), is_shard, "an hgloc shard")
        self.runner = Runner(self.src, s.opts, s.workers)
        try:
            for split in SPLITS:
                recs = plan[split].records
                with progress_bar(total=len(recs), desc=f"{self.src.name}/{split}", unit="frame",
                              mode=s.progress, leave=True) as self.bar:  # fmt: skip
                    for index, start in enumerate(range(0, len(recs), s.frames_per_shard)):
                        chunk = recs[start : start + s.frames_per_shard]
                        self._add(split, self._shard(split, index, chunk))
        finally:
            self.runner.close()
        manifest = self._manifest(plan, problems.entries)
        kept = {sh["file"] for split in SPLITS for sh in manifest["splits"][split]["shards"]}
        for p in out_dir.iterdir():
            if SHARD_RE.match(p.name) and p.name not in kept and is_shard(p):
                p.unlink()
        path = out_dir / MANIFEST_NAME
        write_manifest(path, manifest)
        return path

    def _add(self, split: str, info: dict) -> None:
        self.shards[split].append(info)
        if self.source_size is None and info["frames"]:
            self.source_size = tuple(info["source_size"])

    def _fingerprint(self, recs: list[FrameRecord]) -> str:
        opts = self.s.opts
        rows = [
            [r.seq, r.frame, r.color, r.pose, r.stamp[0], r.stamp[2]]
            + ([r.depth, r.stamp[1]] if opts.depth else [])
            + ([list(r.qt)] if r.qt is not None else [])
            for r in recs
        ]
        size = list(self.source_size) if self.source_size else None
        key = [SCHEMA_VERSION, asdict(opts), size, rows]
        return hashlib.sha256(json.dumps(key).encode()).hexdigest()

    def _shard(self, split: str, index: int, recs: list[FrameRecord]) -> dict:
        """Return the summary of one shard, reusing the file when its fingerprint matches."""
        path = self.out_dir / shard_name(split, index)
        fp = self._fingerprint(recs)
        info = read_shard_summary(path, fp)
        if info is not None and not (self.s.on_error == "fail" and info["skipped"]):
            self.bar.update(len(recs))  # reused (one that skipped frames is rebuilt to raise)
            return info
        manifest = self.out_dir / MANIFEST_NAME
        if manifest.exists() and is_manifest(manifest):
            manifest.unlink()  # the scene is about to change: it is not complete until rewritten
        meta = ShardMeta(self.src.name, split, index, fp)
        out: dict = {}

        def write(tmp: Path) -> None:
            fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
            try:
                guard = GuardedFile(fd)
                with h5py.File(guard, "w") as f:
                    opts = self.s.opts
                    writer = ShardWriter(f, len(recs), meta, compression=opts.compression,
                                         depth=opts.depth)  # fmt: skip
                    out["info"] = self._write_shard(writer, guard, recs)
                guard.check()
            finally:
                os.close(fd)

        atomic_write(path, write, is_ours=is_shard, what="an hgloc shard")
        info = out["info"]
        info["file"] = path.name
        return info

    def _write_shard(self, writer: ShardWriter, guard: GuardedFile, recs) -> dict:
        src, split = self.src, writer.meta.split
        source_size = self.source_size
        for res in self.runner(recs):
            self.bar.update(1)
            rec = res["rec"]
            if (
                res["error"] is None
                and source_size is not None
                and res["source_size"] != source_size
            ):
                h, w = res["source_size"]
                res = {
                    "rec": rec,
                    "file": rec.name("color"),
                    "error": f"scene {src.name!r}: {src.describe(rec, 'color')}: image size "
                    f"{w}x{h} differs from the scene's {source_size[1]}x{source_size[0]} "
                    "(width x height)",
                }
            if res["error"] is not None:
                if self.s.on_error == "fail":
                    raise DataError(res["error"])
                writer.skip({"split": split, "seq": rec.seq, "frame": rec.frame,
                             "file": res["file"], "reason": res["error"]})  # fmt: skip
                continue
            source_size = source_size or res["source_size"]
            writer.add(res, rec.seq, rec.frame)
            guard.check()  # a full disk: stop now rather than decode the rest of the shard
        image_size = smaller_side_size(*source_size, self.s.opts.size) if source_size else (0, 0)
        return writer.finish(image_size, source_size)

    def _manifest(self, plan: dict, listing_skipped: list[dict]) -> dict:
        src, opts = self.src, self.s.opts
        train = self.shards["train"]
        if sum(sh["frames"] for sh in train) == 0:
            raise DataError(
                f"scene {src.name!r}: no usable train frame, cannot compute image statistics"
            )
        mean, std = image_stats(train)
        skipped = list(listing_skipped) + [
            e for split in SPLITS for sh in self.shards[split] for e in sh["skipped"]
        ]
        order = {split: i for i, split in enumerate(SPLITS)}
        skipped.sort(key=lambda e: (order[e["split"]], -1 if e["seq"] is None else e["seq"],
                                    -1 if e["frame"] is None else e["frame"]))  # fmt: skip
        splits = {
            split: {
                "frames": sum(sh["frames"] for sh in self.shards[split]),
                "sequences": sorted(plan[split].sequences),
                "shards": [
                    {"file": sh["file"], "frames": sh["frames"], "fingerprint": sh["fingerprint"]}
                    for sh in self.shards[split]
                ],
            }
            for split in SPLITS
        }
        if getattr(src, "named", False):  # names are not implied by seq/frame: list them
            for split in SPLITS:
                left = {(e["seq"], e["frame"]) for sh in self.shards[split] for e in sh["skipped"]}
                splits[split]["names"] = [
                    r.color for r in plan[split].records if (r.seq, r.frame) not in left
                ]
        poses = [shard_poses(self.out_dir / sh["file"]) for sh in train if sh["frames"]]
        q = np.concatenate([p[0] for p in poses])
        t = np.concatenate([p[1] for p in poses])
        source = {"path": str(src.path.resolve()), "layout": src.layout}
        if getattr(src, "images", None) is not None:
            source["images"] = str(Path(src.images).resolve())
        h, w = smaller_side_size(*self.source_size, opts.size)
        return {
            "schema_version": SCHEMA_VERSION,
            "scene": src.name,
            "dataset": src.dataset,
            "units": src.units,
            "image_size": [h, w],
            "source_image_size": list(self.source_size),
            "mean": mean,
            "std": std,
            "default_beta": default_beta_from_poses(q, t),
            "splits": splits,
            "skipped": skipped,
            "depth": opts.depth,
            "source": source,
            "options": {**asdict(opts), "frames_per_shard": self.s.frames_per_shard},
        }
