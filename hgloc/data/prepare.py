"""Building shards from 7-Scenes: decode, rescale, pose conversion, statistics, atomic writes.

``prepare(root, out)`` turns every scene under ``root`` (folders or official zips, see
:mod:`hgloc.data.sevenscenes`) into ``out/<scene>/<split>-NNNNN.h5`` shards and a
``manifest.json`` written last (schema in ``docs/data-format.md``). Shards are written
under a temporary name and renamed into place, each carrying a fingerprint of its inputs
and options; a rerun reuses every shard whose fingerprint still matches, so an interrupted
run followed by a rerun gives the same files as one clean run, and an unchanged rerun
rewrites nothing.

Each scene's output folder is locked (:func:`hgloc.utils.folder_lock`) for the whole of its
preparation, so a second run on the same folder fails at once instead of deleting the first
one's files. A full disk ends in :class:`~hgloc.errors.DiskFullError` with no temporary
file left and every complete shard intact; files in the way that ``prepare`` did not make
(a foreign ``manifest.json`` or ``train-00000.h5``) are never replaced or deleted.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import multiprocessing as mp
import os
import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import h5py
import numpy as np
import torch
from tqdm.auto import tqdm

from hgloc.data.augment import SHARD_SIZE, resize_smaller_side, smaller_side_size
from hgloc.data.sevenscenes import (
    SPLIT_FILES,
    FrameRecord,
    SceneSource,
    decode_color,
    decode_depth,
    find_scenes,
    open_scene,
    sequence_dirname,
)
from hgloc.data.shards import MANIFEST_NAME, SCHEMA_VERSION, shard_name
from hgloc.errors import DataError
from hgloc.geometry import matrix_to_pose
from hgloc.utils import (
    atomic_write,
    check_replaceable,
    ensure_dir,
    folder_lock,
    remove_stale_temps,
)

__all__ = ["MAX_IMAGE_SIZE", "prepare", "prepare_scene"]

#: Largest ``image_size`` (stored smaller side, pixels); the stored longer side may be at
#: most twice this (aspect kept).
MAX_IMAGE_SIZE = 4096

COMPRESSIONS = ("none", "lzf", "gzip")
ON_ERROR = ("fail", "skip")
SPLITS = tuple(SPLIT_FILES)  # ("train", "test")
_SHARD_RE = re.compile(r"^(train|test)-\d{5}\.h5$")
_BATCH = 8  # frames per worker task


@dataclass(frozen=True)
class _Options:
    """What a shard's content depends on besides its input files (part of the fingerprint)."""

    size: int = SHARD_SIZE
    compression: str = "none"
    depth: bool = False


def prepare(
    root: str | os.PathLike,
    out: str | os.PathLike,
    scenes: Sequence[str] | str | None = None,
    *,
    workers: int | None = None,
    frames_per_shard: int = 1000,
    compression: str = "none",
    on_error: str = "fail",
    depth: bool = False,
    image_size: int = SHARD_SIZE,
    progress: bool = True,
    allow_upscale: bool = True,
) -> list[Path]:
    """Prepare shards of 7-Scenes scenes and return the paths of their manifests.

    Args:
        root: a folder of scene folders (``chess/seq-01/...``) or of official archives
            (``chess.zip`` holding ``chess/seq-01.zip``), or one scene folder.
        out: output folder; scene ``s`` goes to ``out/s/``.
        scenes: names (a list or ``"a,b"``) to prepare; ``None`` prepares every scene found.
        workers: decoding processes; ``None`` uses every core, ``0`` or ``1`` decodes in-process.
        frames_per_shard: most frames per ``.h5`` file.
        compression: ``none``, ``lzf`` or ``gzip`` for the image (and depth) datasets.
        on_error: ``fail`` raises :class:`DataError` on the first bad frame (no manifest is
            left claiming completeness); ``skip`` leaves bad frames out and lists them under
            the manifest's ``skipped``.
        depth: also store depth maps ``(N, H, W)`` uint16 (nearest-neighbour rescale, 0 invalid).
        image_size: smaller side of the stored images in pixels (the paper's 256; the CPU
            demo and the tests use smaller ones); 8 to :data:`MAX_IMAGE_SIZE`, checked
            against the first frame of each scene before any work.
        progress: show a tqdm bar per scene and split.
        allow_upscale: accept an ``image_size`` above the smaller side of a scene's source
            images (upscaling adds no detail; the tests' tiny scenes rely on it).

    Returns:
        ``out/<scene>/manifest.json`` of each prepared scene, in order.

    Raises:
        DataError: no scene in ``root``, an unknown scene name, or bad input (see ``on_error``).
        ValueError: a bad option value, ``image_size`` included.
        FolderBusyError: another process is preparing one of the scenes into ``out``.
        DiskFullError: no space left ("no space left on device: PATH ..."); no temporary
            file is left and every shard already complete stays intact.
        HglocError: ``out`` cannot be created (a parent is a regular file, permission
            denied), or a file in the way was not made by ``prepare``.
    """
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
    if on_error not in ON_ERROR:
        raise ValueError(f"on_error must be one of {ON_ERROR}, got {on_error!r}")
    if frames_per_shard < 1:
        raise ValueError(f"frames_per_shard must be >= 1, got {frames_per_shard}")
    _check_image_size(image_size)
    ensure_dir(out, "output folder", create=False)
    found = find_scenes(root)
    if not found:
        raise DataError(
            f"no 7-Scenes scene in {root}: expected folders <scene>/ or archives <scene>.zip "
            "holding TrainSplit.txt and TestSplit.txt"
        )
    if isinstance(scenes, str):
        scenes = [s.strip() for s in scenes.split(",") if s.strip()]
    names = list(found) if scenes is None else list(dict.fromkeys(scenes))
    unknown = [s for s in names if s not in found]
    if unknown:
        raise DataError(
            f"scene(s) {', '.join(unknown)} not found in {root} (found: {', '.join(found)})"
        )
    opts = _Options(size=image_size, compression=compression, depth=depth)
    manifests = []
    with contextlib.ExitStack() as stack:
        sources = [stack.enter_context(open_scene(root, name)) for name in names]
        for src in sources:  # every check before any work
            _check_image_size(image_size, _first_frame_size(src), src.name, allow_upscale)
        for name in names:  # fail at once if another run holds any of them
            stack.enter_context(_lock(Path(out) / name))
        for src in sources:
            manifests.append(
                _prepare_locked(
                    src,
                    Path(out) / src.name,
                    opts=opts,
                    workers=workers,
                    frames_per_shard=frames_per_shard,
                    on_error=on_error,
                    progress=progress,
                )
            )
    return manifests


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
    for split in SPLITS:
        try:
            for seq in sorted(set(src.split_sequences(split))):
                recs = src.sequence_frames(seq, split)
                if recs:
                    img = decode_color(src.read_color(recs[0]), src.describe(recs[0], "color"))
                    return tuple(img.shape[-2:])
        except DataError:
            return None
    return None


def prepare_scene(
    src: SceneSource,
    out_dir: Path,
    *,
    opts: _Options = _Options(),
    workers: int | None = None,
    frames_per_shard: int = 1000,
    on_error: str = "fail",
    progress: bool = True,
) -> Path:
    """Prepare one opened scene into ``out_dir`` and return its manifest path (see :func:`prepare`).

    ``out_dir`` is locked for the whole preparation (:func:`hgloc.utils.folder_lock`).
    """
    _check_image_size(opts.size, _first_frame_size(src), src.name)
    with _lock(Path(out_dir)):
        return _prepare_locked(
            src,
            Path(out_dir),
            opts=opts,
            workers=workers,
            frames_per_shard=frames_per_shard,
            on_error=on_error,
            progress=progress,
        )


def _prepare_locked(
    src: SceneSource,
    out_dir: Path,
    *,
    opts: _Options,
    workers: int | None,
    frames_per_shard: int,
    on_error: str,
    progress: bool,
) -> Path:
    remove_stale_temps(out_dir)  # what a killed run left; never a live process's file
    skipped: list[dict] = []
    plan = {split: _list_split(src, split, on_error, skipped) for split in SPLITS}
    # Nothing prepare did not make is ever replaced: check what is in the way before work.
    check_replaceable(out_dir / MANIFEST_NAME, _is_manifest, "an hgloc manifest")
    for split in SPLITS:
        n = sum(len(recs) for recs in plan[split].values())
        for index in range(math.ceil(n / frames_per_shard)):
            check_replaceable(out_dir / shard_name(split, index), _is_shard, "an hgloc shard")
    runner = _Runner(src, opts, workers)
    state = _SceneState()
    try:
        for split in SPLITS:
            recs = [r for seq_recs in plan[split].values() for r in seq_recs]
            with tqdm(
                total=len(recs), desc=f"{src.name}/{split}", unit="frame", disable=not progress
            ) as bar:
                for index, start in enumerate(range(0, len(recs), frames_per_shard)):
                    chunk = recs[start : start + frames_per_shard]
                    state.add(
                        split,
                        _shard(
                            src, out_dir, split, index, chunk, opts, on_error, runner, state, bar
                        ),
                    )
    finally:
        runner.close()
    manifest = _manifest(src, plan, state, skipped, opts, frames_per_shard)
    kept = {s["file"] for split in SPLITS for s in manifest["splits"][split]["shards"]}
    for p in out_dir.iterdir():
        if _SHARD_RE.match(p.name) and p.name not in kept and _is_shard(p):
            p.unlink()
    path = out_dir / MANIFEST_NAME
    _write_json_if_changed(path, manifest)
    return path


# -- listing ------------------------------------------------------------------------------


def _list_split(src: SceneSource, split: str, on_error: str, skipped: list) -> dict[int, list]:
    """Return ``{seq: [FrameRecord]}`` of a split; missing/broken sequences obey ``on_error``."""
    out = {}
    for seq in sorted(set(src.split_sequences(split))):
        try:
            out[seq] = src.sequence_frames(seq, split)
        except DataError as err:
            if on_error == "fail":
                raise
            out[seq] = []
            skipped.append(
                {
                    "split": split,
                    "seq": seq,
                    "frame": None,
                    "file": sequence_dirname(seq),
                    "reason": str(err),
                }
            )
    return out


# -- workers ------------------------------------------------------------------------------

_WORKER: dict = {}


def _init_worker(src: SceneSource, opts: _Options) -> None:
    torch.set_num_threads(1)  # one decode per process; threads would oversubscribe the cores
    _WORKER.update(src=src, opts=opts)


def _work_batch(recs: list[FrameRecord]) -> list[dict]:
    return [_work(_WORKER["src"], r, _WORKER["opts"]) for r in recs]


def _work(src: SceneSource, rec: FrameRecord, opts: _Options) -> dict:
    """Return one frame decoded, rescaled and converted, or the error that stopped it."""
    kind = "color"
    try:
        img = decode_color(src.read_color(rec), src.describe(rec, "color"))
        kind = "pose"
        T = src.read_pose(rec)
        try:
            q, t = matrix_to_pose(torch.from_numpy(T))
        except ValueError as err:
            raise DataError(f"{src.describe(rec, 'pose')}: {err}") from None
        kind = "color"
        small = resize_smaller_side(img, opts.size)
        hwc = small.permute(1, 2, 0).contiguous().numpy()
        out = {"rec": rec, "error": None, "image": hwc, "source_size": tuple(img.shape[-2:])}
        out["q"], out["t"] = q.float().numpy(), t.float().numpy()
        out["sum"], out["sumsq"] = _pixel_sums(hwc)
        if opts.depth:
            kind = "depth"
            out["depth"] = _depth(
                decode_depth(src.read_depth(rec), src.describe(rec, "depth")), hwc.shape[:2]
            )
        return out
    except DataError as err:
        msg = str(err)
        if not msg.startswith("scene "):
            msg = f"scene {src.name!r}: {msg}"
        return {"rec": rec, "error": msg, "file": rec.name(kind)}


_LEVELS = np.arange(256, dtype=np.int64)


def _pixel_sums(hwc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return per-channel ``(sum x, sum x^2)`` int64 of a uint8 ``(H, W, 3)`` image (exact)."""
    flat = hwc.reshape(-1, 3)
    hist = np.stack([np.bincount(flat[:, c], minlength=256) for c in range(3)])
    return hist @ _LEVELS, hist @ (_LEVELS * _LEVELS)


def _depth(depth_u16: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Return a depth map with 65535 set to 0 (invalid), nearest-neighbour rescaled to ``size``."""
    d = np.where(depth_u16 == 65535, 0, depth_u16).astype(
        np.float32
    )  # float32 holds uint16 exactly
    if d.shape != tuple(size):
        d = torch.nn.functional.interpolate(
            torch.from_numpy(d)[None, None], size=size, mode="nearest-exact"
        )
        d = d[0, 0].numpy()
    return d.astype(np.uint16)


class _Runner:
    """Decodes frames in order, in-process or in a lazily started pool of processes."""

    def __init__(self, src: SceneSource, opts: _Options, workers: int | None):
        self.src, self.opts = src, opts
        self.workers = len(os.sched_getaffinity(0)) if workers is None else int(workers)
        self.pool = None

    def __call__(self, recs: list[FrameRecord]) -> Iterator[dict]:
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
        if self.pool is not None:
            self.pool.terminate()
            self.pool.join()
            self.pool = None


# -- shards -------------------------------------------------------------------------------


class _SceneState:
    """What the shards of one scene add up to, in scene order."""

    def __init__(self):
        self.source_size: tuple[int, int] | None = None  # set by the first frame kept
        self.shards = {split: [] for split in SPLITS}

    def add(self, split: str, info: dict) -> None:
        self.shards[split].append(info)
        if self.source_size is None and info["frames"]:
            self.source_size = tuple(info["source_size"])


def _fingerprint(opts: _Options, source_size, recs: list[FrameRecord]) -> str:
    rows = [
        [r.seq, r.frame, r.color, r.pose, r.stamp[0], r.stamp[2]]
        + ([r.depth, r.stamp[1]] if opts.depth else [])
        for r in recs
    ]
    key = [SCHEMA_VERSION, asdict(opts), list(source_size) if source_size else None, rows]
    return hashlib.sha256(json.dumps(key).encode()).hexdigest()


def _shard(src, out_dir, split, index, recs, opts, on_error, runner, state, bar) -> dict:
    """Return the summary of one shard, reusing the file when its fingerprint matches."""
    path = out_dir / shard_name(split, index)
    fp = _fingerprint(opts, state.source_size, recs)
    info = _reusable(path, fp, on_error)
    if info is not None:
        bar.update(len(recs))
        return info
    manifest = out_dir / MANIFEST_NAME
    if manifest.exists() and _is_manifest(manifest):
        manifest.unlink()  # the scene is about to change: it is not complete until rewritten
    out: dict = {}

    def write(tmp: Path) -> None:
        fd = os.open(tmp, os.O_RDWR | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        try:
            guard = _GuardedFile(fd)
            with h5py.File(guard, "w") as f:
                out["info"] = _write_shard(
                    f, guard, src, split, index, recs, fp, opts, on_error, runner, state, bar
                )
            guard.check()
        finally:
            os.close(fd)

    atomic_write(path, write, is_ours=_is_shard, what="an hgloc shard")
    info = out["info"]
    info["file"] = path.name
    return info


def _write_shard(f, guard, src, split, index, recs, fp, opts, on_error, runner, state, bar) -> dict:
    writer = _ShardWriter(f, len(recs), opts)
    skipped: list[dict] = []
    source_size = state.source_size
    sums = np.zeros((2, 3), np.int64)
    for res in runner(recs):
        bar.update(1)
        rec = res["rec"]
        if res["error"] is None and source_size is not None and res["source_size"] != source_size:
            h, w = res["source_size"]
            res = {
                "rec": rec,
                "file": rec.name("color"),
                "error": f"scene {src.name!r}: {src.describe(rec, 'color')}: image size {w}x{h} "
                f"differs from the scene's {source_size[1]}x{source_size[0]} (width x height)",
            }
        if res["error"] is not None:
            if on_error == "fail":
                raise DataError(res["error"])
            skipped.append(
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
        writer.add(res)
        sums += np.stack([res["sum"], res["sumsq"]])
        guard.check()  # a full disk: stop now rather than decode the rest of the shard
    image_size = smaller_side_size(*source_size, opts.size) if source_size else (0, 0)
    writer.finish(image_size)
    attrs = {
        "schema_version": SCHEMA_VERSION,
        "scene": src.name,
        "split": split,
        "shard_index": index,
        "fingerprint": fp,
        "image_size": np.array(image_size, np.int64),
        "source_size": np.array(source_size or (0, 0), np.int64),
        "pixel_sum": sums[0],
        "pixel_sumsq": sums[1],
        "pixel_count": np.int64(writer.n * image_size[0] * image_size[1]),
        "skipped": json.dumps(skipped),
        "depth": opts.depth,
    }
    f.attrs.update(attrs)
    return _info(f, attrs)


def _info(f: h5py.File, attrs) -> dict:
    return {
        "file": Path(str(f.filename)).name,
        "frames": int(f["q"].shape[0]),
        "fingerprint": str(attrs["fingerprint"]),
        "image_size": [int(v) for v in attrs["image_size"]],
        "source_size": [int(v) for v in attrs["source_size"]],
        "sum": [int(v) for v in attrs["pixel_sum"]],
        "sumsq": [int(v) for v in attrs["pixel_sumsq"]],
        "count": int(attrs["pixel_count"]),
        "skipped": json.loads(attrs["skipped"]),
    }


def _reusable(path: Path, fp: str, on_error: str) -> dict | None:
    """Return the summary of an existing shard with fingerprint ``fp``, else None."""
    if not path.is_file():
        return None
    try:
        with h5py.File(path, "r") as f:
            a = f.attrs
            if a.get("schema_version") != SCHEMA_VERSION or a.get("fingerprint") != fp:
                return None
            info = _info(f, a)
    except (OSError, KeyError, ValueError):
        return None
    if on_error == "fail" and info["skipped"]:
        return None  # rebuilt so that the bad frame raises
    info["file"] = path.name
    return info


class _ShardWriter:
    """Appends frames to one shard's datasets, created at the first frame's image size."""

    def __init__(self, f: h5py.File, capacity: int, opts: _Options):
        self.f, self.cap, self.opts, self.n = f, max(capacity, 1), opts, 0
        self.created = False

    def _create(self, h: int, w: int) -> None:
        f, cap = self.f, self.cap
        comp = None if self.opts.compression == "none" else self.opts.compression
        chunked = h > 0 and w > 0
        img = (
            {"chunks": (1, h, w, 3), "maxshape": (None, h, w, 3), "compression": comp}
            if chunked
            else {}
        )
        f.create_dataset("images", shape=(cap if chunked else 0, h, w, 3), dtype=np.uint8, **img)
        if self.opts.depth:
            d = (
                {"chunks": (1, h, w), "maxshape": (None, h, w), "compression": comp}
                if chunked
                else {}
            )
            f.create_dataset("depth", shape=(cap if chunked else 0, h, w), dtype=np.uint16, **d)
        for name, shape, dtype in (("q", (4,), np.float32), ("t", (3,), np.float32)):
            f.create_dataset(name, shape=(cap, *shape), maxshape=(None, *shape), dtype=dtype)
        for name in ("seq", "frame"):
            f.create_dataset(name, shape=(cap,), maxshape=(None,), dtype=np.int32)
        self.created = True

    def add(self, res: dict) -> None:
        if not self.created:
            self._create(*res["image"].shape[:2])
        i, f = self.n, self.f
        f["images"][i] = res["image"]
        if self.opts.depth:
            f["depth"][i] = res["depth"]
        f["q"][i], f["t"][i] = res["q"], res["t"]
        f["seq"][i], f["frame"][i] = res["rec"].seq, res["rec"].frame
        self.n += 1

    def finish(self, image_size: tuple[int, int]) -> None:
        if not self.created:
            self._create(*image_size)
        for ds in self.f.values():
            if ds.maxshape[0] is None:
                ds.resize(self.n, axis=0)


# -- manifest -----------------------------------------------------------------------------


def _stats(shards: Iterable[dict]) -> tuple[list[float], list[float]]:
    """Return per-channel mean and std on the 0..1 scale from exact integer pixel sums."""
    s, ss, n = [0, 0, 0], [0, 0, 0], 0
    for info in shards:
        s = [a + b for a, b in zip(s, info["sum"])]
        ss = [a + b for a, b in zip(ss, info["sumsq"])]
        n += info["count"]
    mean = [v / n / 255 for v in s]
    var = [max(v2 * n - v * v, 0) / (n * n) for v, v2 in zip(s, ss)]  # exact in Python ints
    return mean, [float(np.sqrt(v)) / 255 for v in var]


def _manifest(src, plan, state, skipped, opts, frames_per_shard) -> dict:
    train = state.shards["train"]
    if sum(s["frames"] for s in train) == 0:
        raise DataError(
            f"scene {src.name!r}: no usable train frame, cannot compute image statistics"
        )
    mean, std = _stats(train)
    all_skipped = list(skipped) + [
        e for split in SPLITS for s in state.shards[split] for e in s["skipped"]
    ]
    order = {s: i for i, s in enumerate(SPLITS)}
    all_skipped.sort(
        key=lambda e: (order[e["split"]], e["seq"], -1 if e["frame"] is None else e["frame"])
    )
    splits = {
        split: {
            "frames": sum(s["frames"] for s in state.shards[split]),
            "sequences": sorted(plan[split]),
            "shards": [
                {"file": s["file"], "frames": s["frames"], "fingerprint": s["fingerprint"]}
                for s in state.shards[split]
            ],
        }
        for split in SPLITS
    }
    h, w = smaller_side_size(*state.source_size, opts.size)
    return {
        "schema_version": SCHEMA_VERSION,
        "scene": src.name,
        "image_size": [h, w],
        "source_image_size": list(state.source_size),
        "mean": mean,
        "std": std,
        "splits": splits,
        "skipped": all_skipped,
        "depth": opts.depth,
        "source": {"path": str(src.path.resolve()), "layout": src.layout},
        "options": {**asdict(opts), "frames_per_shard": frames_per_shard},
    }


def _write_json_if_changed(path: Path, obj: dict) -> None:
    text = json.dumps(obj, indent=2) + "\n"
    with contextlib.suppress(OSError, UnicodeDecodeError):
        if path.is_file() and path.read_text() == text:
            return
    atomic_write(path, lambda tmp: tmp.write_text(text), is_ours=_is_manifest,
                 what="an hgloc manifest")  # fmt: skip


# -- what prepare made ----------------------------------------------------------------------


def _is_shard(path: Path) -> bool:
    """Whether ``path`` is an HDF5 shard that prepare wrote (its schema attributes)."""
    try:
        with h5py.File(path, "r") as f:
            return "schema_version" in f.attrs and "fingerprint" in f.attrs
    except Exception:  # not HDF5, unreadable, a folder...
        return False


def _is_manifest(path: Path) -> bool:
    """Whether ``path`` is a manifest that prepare wrote (a JSON object with its keys)."""
    try:
        if path.stat().st_size > 64 << 20:
            return False
        m = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return False
    return isinstance(m, dict) and {"schema_version", "scene", "splits"} <= m.keys()


# -- writing through a full disk -----------------------------------------------------------


class _GuardedFile:
    """The file object h5py writes a shard through (its ``fileobj`` driver).

    HDF5 must never see a failed write: closing a file after one crashes the process (a
    segfault at close or at exit, seen with h5py 3.16 / HDF5 2.0 on a full disk). So the
    first ``OSError`` (ENOSPC...) is kept in :attr:`error`; from then on writes go to memory
    (reads are served from there, so HDF5 stays consistent) until the file is closed and
    :meth:`check` raises the error. The shard writer checks after every frame, so little
    more than one frame and HDF5's caches is held in memory.
    """

    def __init__(self, fd: int):
        self.fd, self.pos = fd, 0
        self.error: OSError | None = None
        self._mem: list[tuple[int, bytes]] = []  # writes after the failure, in order
        self._size = 0  # logical file size after the failure
        self._disk = 0  # bytes of the file on disk still valid after the failure

    def check(self) -> None:
        """Raise the write error met so far, if any."""
        if self.error is not None:
            raise self.error

    def _fail(self, err: OSError) -> None:
        if self.error is None:
            self.error = err
            self._size = self._disk = os.fstat(self.fd).st_size

    def seek(self, offset: int, whence: int = 0) -> int:
        if whence == 0:
            self.pos = offset
        elif whence == 1:
            self.pos += offset
        else:
            self.pos = self._eof() + offset
        return self.pos

    def tell(self) -> int:
        return self.pos

    def _eof(self) -> int:
        return os.fstat(self.fd).st_size if self.error is None else self._size

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        n = len(view)
        if self.error is None:
            try:
                done = 0
                while done < n:
                    done += _pwrite(self.fd, view[done:], self.pos + done)
            except OSError as err:
                self._fail(err)
        if self.error is not None:
            self._mem.append((self.pos, bytes(view)))
            self._size = max(self._size, self.pos + n)
        self.pos += n
        return n

    def readinto(self, buf) -> int:
        view = memoryview(buf).cast("B")
        start = self.pos
        if self.error is None:
            got = _pread_into(self.fd, view, start)
        else:
            end = min(start + len(view), self._size)
            got = max(0, end - start)
            on_disk = _pread_into(self.fd, view[: max(0, min(end, self._disk) - start)], start)
            view[on_disk:got] = bytes(got - on_disk)
            for off, data in self._mem:
                lo, hi = max(off, start), min(off + len(data), end)
                if lo < hi:
                    view[lo - start : hi - start] = data[lo - off : hi - off]
        self.pos += got
        return got

    def read(self, n: int = -1) -> bytes:
        n = max(self._eof() - self.pos, 0) if n is None or n < 0 else n
        buf = bytearray(n)
        return bytes(buf[: self.readinto(buf)])

    def truncate(self, size: int | None = None) -> int:
        size = self.pos if size is None else size
        if self.error is None:
            try:
                os.ftruncate(self.fd, size)
                return size
            except OSError as err:
                self._fail(err)
        self._size, self._disk = size, min(self._disk, size)
        self._mem = [(o, d[: size - o]) for o, d in self._mem if o < size]
        return size

    def flush(self) -> None:
        pass  # unbuffered: every write went to the OS already

    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True


_pwrite: Callable[[int, memoryview, int], int] = os.pwrite  # patched by the tests


def _pread_into(fd: int, view: memoryview, offset: int) -> int:
    """Read into ``view`` from ``offset`` until it is full or the file ends; return the count."""
    done = 0
    while done < len(view):
        n = os.preadv(fd, [view[done:]], offset + done)
        if n == 0:
            break
        done += n
    return done
