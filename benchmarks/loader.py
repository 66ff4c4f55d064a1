"""Loader throughput: normalised 224-crop batches per second from shards vs from PNGs.

Compares, on the same frames and with the same number of DataLoader workers:

(a) ``ShardDataset`` + ``DataLoader`` + :class:`hgloc.data.TrainAugment` on the batch,
(b) the same with ``in_memory=True``,
(c) the baseline: the original PNGs read with PIL and ``torchvision.transforms`` per sample
    (``Resize(256)``, ``RandomCrop(224)``, ``ToTensor``, ``Normalize``).

Run: ``python -m benchmarks.loader [--frames 200] [--workers 2]`` (a synthetic 640x480 scene
in a temporary folder) or ``--root PATH --scene NAME`` for a real 7-Scenes scene.
"""

from __future__ import annotations

import argparse
import io
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch.utils.data import DataLoader, Dataset

from benchmarks import print_rows
from hgloc.data.augment import TrainAugment
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.data.readers.sevenscenes import open_scene
from hgloc.data.readers.sevenscenes.layout import (
    format_pose,
    format_split,
    frame_stem,
    sequence_dirname,
)
from hgloc.data.shards import ShardDataset

BATCH = 40


def make_scene(
    root: Path, name: str = "bench", frames: int = 200, test_frames: int = 8, seed: int = 0
) -> Path:
    """Write a 7-Scenes-format scene of 640x480 noise-textured PNGs; return its folder.

    The texture is smooth noise plus fine grain, so the PNGs compress about as much as real
    7-Scenes colour images (~0.5 MB) rather than being incompressible.
    """
    rng = np.random.default_rng(seed)
    scene = Path(root) / name
    (scene / "TrainSplit.txt").parent.mkdir(parents=True, exist_ok=True)
    (scene / "TrainSplit.txt").write_text(format_split([1]))
    (scene / "TestSplit.txt").write_text(format_split([2]))
    for seq, count in ((1, frames), (2, test_frames)):
        sdir = scene / sequence_dirname(seq)
        sdir.mkdir(exist_ok=True)
        for i in range(count):
            coarse = rng.uniform(0, 255, size=(30, 40, 3)).astype(np.float32)
            smooth = np.asarray(
                Image.fromarray(coarse.astype(np.uint8)).resize((640, 480), Image.BICUBIC)
            )
            img = np.clip(smooth + rng.normal(0, 6, size=smooth.shape), 0, 255).astype(np.uint8)
            buf = io.BytesIO()
            Image.fromarray(img).save(buf, format="PNG")
            (sdir / f"{frame_stem(i)}.color.png").write_bytes(buf.getvalue())
            depth = rng.integers(500, 4000, size=(480, 640)).astype(np.uint16)
            Image.fromarray(depth).save(sdir / f"{frame_stem(i)}.depth.png")
            T = np.eye(4)
            T[:3, 3] = rng.normal(size=3)
            (sdir / f"{frame_stem(i)}.pose.txt").write_text(format_pose(T))
    return scene


class PngDataset(Dataset):
    """The baseline: PIL decode and torchvision transforms per sample, from the original PNGs."""

    def __init__(self, paths: list[Path], mean, std):
        from torchvision import transforms as T

        self.paths = paths
        self.tf = T.Compose(
            [T.Resize(256), T.RandomCrop(224), T.ToTensor(), T.Normalize(mean, std)]
        )

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i: int) -> torch.Tensor:
        with Image.open(self.paths[i]) as im:
            return self.tf(im.convert("RGB"))


def _rate(loader: DataLoader, augment, epochs: int) -> float:
    """Return images per second over ``epochs`` timed passes after one warm-up pass."""
    n = 0
    for epoch in range(epochs + 1):
        if epoch == 1:
            start, n = time.perf_counter(), 0
        for batch in loader:
            x = augment(batch["image"]) if augment is not None else batch
            n += x.shape[0]
    return n / (time.perf_counter() - start)


def machine() -> str:
    gpu = torch.cuda.get_device_name() if torch.cuda.is_available() else "no GPU"
    return f"{os.cpu_count()}-core {platform.machine()} CPU, {gpu}"


def run(root: Path, scene: str, out: Path, workers: int, epochs: int) -> list[dict]:
    prepare(PrepareConfig(root=root, out=out, scenes=[scene], workers=workers, progress=False))
    src = open_scene(root, scene)
    if src.layout != "folder":
        raise SystemExit("the PNG baseline needs the extracted folder layout")
    paths = [src.path / r.color for r in src.frames("train")]
    common = {"batch_size": BATCH, "shuffle": True, "num_workers": workers, "drop_last": False}
    if workers > 0:
        common["persistent_workers"] = True
    rows = []
    for method, in_memory in (("shards", False), ("shards in_memory", True)):
        ds = ShardDataset(out, scene, "train", in_memory=in_memory)
        aug = TrainAugment((224, 224), ds.mean, ds.std)
        rows.append(
            {"method": method, "images_per_s": _rate(DataLoader(ds, **common), aug, epochs)}
        )
    png = PngDataset(paths, ds.mean, ds.std)
    rows.append(
        {
            "method": "PNG + torchvision (baseline)",
            "images_per_s": _rate(DataLoader(png, **common), None, epochs),
        }
    )
    base = rows[-1]["images_per_s"]
    for r in rows:
        r.update(
            benchmark="loader",
            ratio_vs_png=r["images_per_s"] / base,
            frames=len(paths),
            workers=workers,
            batch=BATCH,
            machine=machine(),
        )
    return rows


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    p.add_argument(
        "--frames", type=int, default=200, help="synthetic train frames (default: %(default)s)"
    )
    p.add_argument(
        "--root", type=Path, help="a 7-Scenes root (folder layout) instead of a synthetic scene"
    )
    p.add_argument("--scene", default="bench", help="scene under --root (default: %(default)s)")
    p.add_argument(
        "--workers",
        type=int,
        default=min(2, os.cpu_count() or 1),
        help="DataLoader and prepare workers (default: %(default)s)",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads of the main process, which augments the batches while the workers "
        "use the cores; more than 1 oversubscribes a small CPU (default: %(default)s)",
    )
    p.add_argument(
        "--epochs", type=int, default=2, help="timed passes after a warm-up (default: %(default)s)"
    )
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        root, scene = (args.root, args.scene) if args.root else (tmp / "src", "bench")
        if args.root is None:
            make_scene(root, frames=args.frames)
        rows = run(root, scene, tmp / "out", args.workers, args.epochs)
    print(
        f"loader throughput, batch {BATCH}, 224 crops, {rows[0]['frames']} frames, "
        f"{args.workers} workers, {rows[0]['machine']}"
    )
    print_rows(
        rows,
        [
            ("method", "method", "32s"),
            ("images/s", "images_per_s", "10.1f"),
            ("vs PNG", "ratio_vs_png", "7.1fx"),
        ],
    )
    return rows


if __name__ == "__main__":
    main()
