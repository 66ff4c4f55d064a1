"""One scene's preparation into its (locked) output folder: plan, shards, manifest.

:func:`hgloc.data.prepare.pipeline.prepare` checks the options and every scene, locks the output
folders and runs a :class:`SceneJob` per scene: list the splits, refuse files in the way
that prepare did not make, write each shard (decoded by :mod:`hgloc.data.prepare.workers`, written
through :class:`~hgloc.data.prepare.guard.GuardedFile` so a full disk stops it cleanly) unless one
with the same fingerprint is there already, remove shards no longer listed, and write the
manifest last (:mod:`hgloc.data.prepare.schema`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from collections import Counter
from dataclasses import asdict
from pathlib import Path

import h5py
import numpy as np

from hgloc.core.atomic import atomic_write, check_replaceable, remove_stale_temps
from hgloc.core.errors import DataError
from hgloc.core.progress import progress as progress_bar
from hgloc.data.augment import smaller_side_size
from hgloc.data.prepare.config import INFO_CAMERA
from hgloc.data.prepare.depth import manifest_block
from hgloc.data.prepare.guard import GuardedFile
from hgloc.data.prepare.posesets import PoseSets
from hgloc.data.prepare.schema import (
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
from hgloc.data.prepare.stats import default_beta_from_poses, image_stats
from hgloc.data.prepare.workers import Runner, ShardOptions
from hgloc.data.readers.base import SPLITS, FrameRecord, Problems, SceneSource

__all__ = ["SceneJob", "Settings"]


@dataclasses.dataclass(frozen=True)
class Settings:
    """How a scene is prepared (everything but the scene and the output folder)."""

    opts: ShardOptions
    workers: int | None
    frames_per_shard: int
    on_error: str
    progress: str  # a hgloc.core.progress.PROGRESS_MODES value


def _options(opts: ShardOptions) -> dict:
    """The shard options as the fingerprint and the manifest hold them (None left out)."""
    return {k: v for k, v in asdict(opts).items() if v is not None}


class SceneJob:
    """The preparation of one scene into its (locked) output folder."""

    def __init__(
        self, src: SceneSource, out_dir: Path, settings: Settings, pose_sets: PoseSets | None = None
    ):
        """Set up the job; nothing is read or written before :meth:`run`.

        Args:
            src: the scene's source (a reader's :class:`~hgloc.data.readers.base.SceneSource`).
            out_dir: the scene's output folder (``OUT/<scene>``), existing and locked.
            settings: how the scene is prepared.
            pose_sets: the pose sets of ``prepare --pose-source``; None for the scene's own
                poses only.
        """
        self.src, self.out_dir, self.s = src, out_dir, settings
        self.pose_sets = pose_sets  # several ground truths (prepare --pose-source)
        self.source_size: tuple[int, int] | None = None  # set by the first frame kept
        self.shards: dict[str, list[dict]] = {split: [] for split in SPLITS}
        self.runner: Runner | None = None
        self.bar = None

    def run(self) -> Path:
        """Prepare the scene: write (or reuse) its shards, then its manifest.

        Returns:
            The path of the manifest written.

        Raises:
            DataError: a bad frame with ``on_error="fail"``, or no usable training frame.
            HglocError: a file in the way (a manifest or shard name) that prepare did not
                write.
        """
        out_dir, s = self.out_dir, self.s
        remove_stale_temps(out_dir)  # what a killed run left; never a live process's file
        problems = Problems(s.on_error)
        plan = {split: self.src.list_split(split, problems) for split in SPLITS}
        if self.pose_sets is not None:  # every frame needs a pose in every set
            plan = {
                split: self.pose_sets.check(plan[split], split, problems, self.src)
                for split in SPLITS
            }
        # Nothing prepare did not make is ever replaced: check what is in the way before work.
        check_replaceable(out_dir / MANIFEST_NAME, is_manifest, "an hgloc manifest")
        for split in SPLITS:
            for index in range(math.ceil(len(plan[split].records) / s.frames_per_shard)):
                check_replaceable(out_dir / shard_name(split, index), is_shard, "an hgloc shard")
        self.runner = Runner(self.src, s.opts, s.workers)
        try:
            for split in SPLITS:
                recs = plan[split].records
                with progress_bar(
                    total=len(recs),
                    desc=f"{self.src.name}/{split}",
                    unit="frame",
                    mode=s.progress,
                    leave=True,
                ) as self.bar:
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
            + (self.pose_sets.fingerprint_row(r) if self.pose_sets is not None else [])
            for r in recs
        ]
        size = list(self.source_size) if self.source_size else None
        key = [SCHEMA_VERSION, _options(opts), size, rows]
        if self.pose_sets is not None:
            key.append(list(self.pose_sets.sources))
        if opts.depth and opts.depth_camera == INFO_CAMERA:  # the depth's cameras: info.txt
            key.append(self.src.intrinsics)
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
                    sets = self.pose_sets.sources if self.pose_sets is not None else ()
                    writer = ShardWriter(
                        f,
                        len(recs),
                        meta,
                        compression=opts.compression,
                        depth=opts.depth,
                        pose_sources=sets,
                    )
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
                writer.skip(
                    {
                        "split": split,
                        "seq": rec.seq,
                        "frame": rec.frame,
                        "file": res["file"],
                        "reason": res["error"],
                    }
                )
                continue
            source_size = source_size or res["source_size"]
            if self.pose_sets is not None:
                res = self.pose_sets.attach(res, split)
            writer.add(res, rec.seq, rec.frame)
            guard.check()  # a full disk: stop now rather than decode the rest of the shard
        image_size = smaller_side_size(*source_size, self.s.opts.size) if source_size else (0, 0)
        return writer.finish(image_size, source_size)

    def _depth_block(self, shard_size) -> dict:
        """The manifest's ``depth`` block: the camera used and its intrinsics at ``shard_size``."""
        camera = self.s.opts.depth_camera or "kinect"
        info = self.src.intrinsics if camera == INFO_CAMERA else None
        return manifest_block(camera, self.source_size, shard_size, info)

    def _manifest(self, plan: dict, listing_skipped: list[dict]) -> dict:
        src, opts = self.src, self.s.opts
        train = self.shards["train"]
        if sum(sh["frames"] for sh in train) == 0:
            raise DataError(
                f"scene {src.name!r}: no usable train frame, cannot compute image statistics"
                + _why_none(src.name, listing_skipped, train)
            )
        mean, std = image_stats(train)
        skipped = list(listing_skipped) + [
            e for split in SPLITS for sh in self.shards[split] for e in sh["skipped"]
        ]
        order = {split: i for i, split in enumerate(SPLITS)}
        skipped.sort(
            key=lambda e: (
                order[e["split"]],
                -1 if e["seq"] is None else e["seq"],
                -1 if e["frame"] is None else e["frame"],
            )
        )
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
        if getattr(src, "intrinsics", None) is not None:  # 12-Scenes' info.txt
            source["intrinsics"] = src.intrinsics
        h, w = smaller_side_size(*self.source_size, opts.size)
        extra = {}
        if self.pose_sets is not None:
            extra["pose_sources"] = list(self.pose_sets.sources)
            source["pgt"] = self.pose_sets.describe()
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
            "depth": self._depth_block((h, w)) if opts.depth else False,
            "source": source,
            "options": {**_options(opts), "frames_per_shard": self.s.frames_per_shard},
            **extra,
        }


def _why_none(scene: str, listing_skipped: list[dict], train: list[dict]) -> str:
    """Why no training frame was kept (``--on-error skip``): the most common reason, counted.

    One reason for every frame (an ``info.txt`` that does not fit the images, a depth camera
    the scene has not) would otherwise be hidden behind "no usable train frame".
    """
    skipped = [e for e in listing_skipped if e["split"] == "train"]
    skipped += [e for sh in train for e in sh["skipped"]]
    if not skipped:
        return ""
    counts = Counter(e["reason"] for e in skipped)  # first seen first among equals
    reason, n = counts.most_common(1)[0]
    reason = reason.removeprefix(f"scene {scene!r}: ")
    rest = len(skipped) - n
    other = f"; {rest} for other reasons" if rest else ""
    return f": all {len(skipped)} were skipped, {n} because {reason}{other}"
