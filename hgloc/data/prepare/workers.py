"""Decoding frames for ``prepare``: image, pose, depth and pixel sums, in-process or in a pool."""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch

from hgloc.core.errors import DataError
from hgloc.data.augment import DEFAULT_IMAGE_SIZE, resize_smaller_side
from hgloc.data.images import decode_color, decode_depth
from hgloc.data.prepare.config import INFO_CAMERA
from hgloc.data.prepare.depth import register_to_shard
from hgloc.data.prepare.stats import pixel_sums
from hgloc.data.readers.base import FrameRecord, SceneSource

__all__ = ["Runner", "ShardOptions"]

_BATCH = 8  # frames per worker task


@dataclass(frozen=True)
class ShardOptions:
    """What a shard's content depends on besides its input files (part of the fingerprint)."""

    size: int = DEFAULT_IMAGE_SIZE
    compression: str = "none"
    depth: bool = False
    #: with ``depth``: a :data:`hgloc.data.prepare.config.DEPTH_CAMERAS` value, the scene's
    #: (None otherwise, and left out of the fingerprint, so shards without depth keep theirs;
    #: ``12scenes`` reads the source's ``intrinsics``, its ``info.txt``)
    depth_camera: str | None = None


_WORKER: dict = {}


def _init_worker(src: SceneSource, opts: ShardOptions) -> None:
    torch.set_num_threads(1)  # one decode per process; threads would oversubscribe the cores
    _WORKER.update(src=src, opts=opts)


def _work_batch(recs: list[FrameRecord]) -> list[dict]:
    return [_work(_WORKER["src"], r, _WORKER["opts"]) for r in recs]


def _work(src: SceneSource, rec: FrameRecord, opts: ShardOptions) -> dict:
    """Return one frame decoded, rescaled and converted, or the error that stopped it."""
    kind = "color"
    try:
        img = decode_color(src.read_color(rec), src.describe(rec, "color"))
        kind = "pose"
        q, t = src.camera_pose(rec)
        kind = "color"
        small = resize_smaller_side(img, opts.size)
        hwc = small.permute(1, 2, 0).contiguous().numpy()
        out = {"rec": rec, "error": None, "image": hwc, "source_size": tuple(img.shape[-2:])}
        out["q"], out["t"] = q.astype(np.float32), t.astype(np.float32)
        out["sum"], out["sumsq"] = pixel_sums(hwc)
        if opts.depth:
            kind = "depth"
            raw = decode_depth(src.read_depth(rec), src.describe(rec, "depth"))
            camera = opts.depth_camera or "kinect"
            info = src.intrinsics if camera == INFO_CAMERA else None  # the room's info.txt
            out["depth"] = register_to_shard(
                raw, camera, tuple(img.shape[-2:]), hwc.shape[:2], info
            )
        return out
    except DataError as err:
        msg = str(err)
        if not msg.startswith("scene "):
            msg = f"scene {src.name!r}: {msg}"
        return {"rec": rec, "error": msg, "file": rec.name(kind)}


class Runner:
    """Decodes frames in order, in-process or in a lazily started pool of processes.

    ``runner(recs)`` yields one result per record, in order: ``{"rec", "error": None,
    "image", "source_size", "q", "t", "sum", "sumsq"[, "depth"]}`` or ``{"rec", "error",
    "file"}``.
    """

    def __init__(self, src: SceneSource, opts: ShardOptions, workers: int | None):
        """Set up the runner; no process starts before the first call.

        Args:
            src: the scene whose frames are decoded (pickled into each worker process).
            opts: how each frame is converted (stored size, depth).
            workers: decoding processes; 0 or 1: in-process; None: one per CPU core this
                process may run on.
        """
        self.src, self.opts = src, opts
        self.workers = len(os.sched_getaffinity(0)) if workers is None else int(workers)
        self.pool = None

    def __call__(self, recs: list[FrameRecord]) -> Iterator[dict]:
        """Return an iterator of the results of ``recs``, in order (see the class).

        Args:
            recs: the frames to decode.
        """
        if self.workers <= 1:
            return (_work(self.src, r, self.opts) for r in recs)
        if self.pool is None:
            methods = mp.get_all_start_methods()
            ctx = mp.get_context("fork" if "fork" in methods else "spawn")
            self.pool = ctx.Pool(
                self.workers, initializer=_init_worker, initargs=(self.src, self.opts)
            )
        batches = [recs[i : i + _BATCH] for i in range(0, len(recs), _BATCH)]
        return (res for batch in self.pool.imap(_work_batch, batches) for res in batch)

    def close(self) -> None:
        """Stop the worker processes, if any were started (a later call starts new ones)."""
        if self.pool is not None:
            self.pool.terminate()
            self.pool.join()
            self.pool = None
