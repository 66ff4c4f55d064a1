"""Prepare throughput (frames/s) against decode-only time on the same files.

Rows: PNG decode alone (in-process), decode + rescale to 256 (in-process), ``prepare`` with
``workers=0`` and with ``--workers`` processes from the folder layout, and ``prepare`` from
the official zip layout (nested stored ``seq-XX.zip``, read in place).

Run: ``python -m benchmarks.prepare [--frames 200] [--workers 2]``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
import zipfile
from pathlib import Path

import torch

from benchmarks import print_rows
from benchmarks.loader import machine, make_scene
from hgloc.data.augment import resize_smaller_side
from hgloc.data.images import decode_color
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.data.readers.sevenscenes import open_scene


def zip_scene(scene: Path, out_root: Path) -> Path:
    """Write ``scene`` as the official archive ``out_root/<name>.zip`` (stored nested zips)."""
    out_root.mkdir(parents=True, exist_ok=True)
    path = out_root / f"{scene.name}.zip"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as outer:
        for split_file in ("TrainSplit.txt", "TestSplit.txt"):
            outer.write(scene / split_file, f"{scene.name}/{split_file}")
        for sdir in sorted(p for p in scene.iterdir() if p.is_dir()):
            inner_path = out_root / f"{sdir.name}.zip"
            with zipfile.ZipFile(inner_path, "w", zipfile.ZIP_STORED) as inner:
                for f in sorted(sdir.iterdir()):
                    inner.write(f, f"{sdir.name}/{f.name}")
            outer.write(inner_path, f"{scene.name}/{sdir.name}.zip")
            inner_path.unlink()
    return path


def _timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def run(root: Path, scene: str, tmp: Path, workers: int, with_zip: bool = True) -> list[dict]:
    src = open_scene(root, scene)
    recs = src.frames("train") + src.frames("test")
    n = len(recs)
    blobs = [src.read_color(r) for r in recs]  # decode rows exclude file reading

    def decode():
        for b in blobs:
            decode_color(b)

    def decode_resize():
        for b in blobs:
            resize_smaller_side(decode_color(b))

    rows = [
        ("decode only (in-process)", _timed(decode)),
        ("decode + resize (in-process)", _timed(decode_resize)),
        (
            "prepare workers=0",
            _timed(
                lambda: prepare(
                    PrepareConfig(
                        root=root, out=tmp / "o0", scenes=[scene], workers=0, progress=False
                    )
                )
            ),
        ),
        (
            f"prepare workers={workers}",
            _timed(
                lambda: prepare(
                    PrepareConfig(
                        root=root, out=tmp / "oN", scenes=[scene], workers=workers, progress=False
                    )
                )
            ),
        ),
    ]
    if with_zip and src.layout == "folder":
        zroot = tmp / "zip"
        zip_scene(src.path, zroot)
        t = _timed(
            lambda: prepare(
                PrepareConfig(
                    root=zroot, out=tmp / "oz", scenes=[scene], workers=workers, progress=False
                )
            )
        )
        rows.append((f"prepare from zip workers={workers}", t))
    base = n / rows[0][1]
    return [
        {
            "benchmark": "prepare",
            "method": name,
            "frames_per_s": n / t,
            "ratio_vs_decode": n / t / base,
            "frames": n,
            "workers": workers,
            "machine": machine(),
        }
        for name, t in rows
    ]


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    p.add_argument(
        "--frames", type=int, default=200, help="synthetic train frames (default: %(default)s)"
    )
    p.add_argument("--root", type=Path, help="a 7-Scenes root instead of a synthetic scene")
    p.add_argument("--scene", default="bench", help="scene under --root (default: %(default)s)")
    p.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="prepare worker processes (default: all cores, %(default)s)",
    )
    p.add_argument("--no-zip", action="store_true", help="skip the zip-layout row")
    args = p.parse_args(argv)
    torch.set_num_threads(1)  # rows compare per-process work; prepare's workers use 1 each
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        root, scene = (args.root, args.scene) if args.root else (tmp / "src", "bench")
        if args.root is None:
            make_scene(root, frames=args.frames)
        rows = run(root, scene, tmp, args.workers, with_zip=not args.no_zip)
    print(f"prepare throughput, {rows[0]['frames']} frames of 640x480, {rows[0]['machine']}")
    print_rows(
        rows,
        [
            ("method", "method", "36s"),
            ("frames/s", "frames_per_s", "9.1f"),
            ("vs decode", "ratio_vs_decode", "9.2fx"),
        ],
    )
    return rows


if __name__ == "__main__":
    main()
