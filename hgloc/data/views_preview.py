"""``hgloc views``: warped views of a prepared scene written as PNGs with their poses, to look at.

``hgloc views DATA --scene S --out DIR --count K`` takes ``K`` frames spread evenly over a
split of a scene prepared with ``--depth``, moves each camera as ``hgloc train
--novel-views`` does (:class:`hgloc.data.novel_views.NovelViews`, the same
``--view-shift``/``--view-rot``), and writes ``DIR/view-NNNN.png`` (the warped view at the
stored size; invalid pixels in the scene mean), ``DIR/poses.txt`` (their moved cameras'
poses as a pose list, ``name qw qx qy qz tx ty tz``, camera-to-world, the labels'
convention: :mod:`hgloc.data.readers.posefile`) and ``DIR/views.json`` (per view: the source
frame, its pose, the valid fraction).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from hgloc.atomic import atomic_write, ensure_dir
from hgloc.data.novel_views import NovelViews
from hgloc.data.readers.posefile import write_poses
from hgloc.data.shards import ShardDataset
from hgloc.options import option

__all__ = ["ViewsConfig", "write_views"]


@dataclass(frozen=True)
class ViewsConfig:
    """``hgloc views``' options."""

    data: Path = option(
        positional=True, parse=Path, help="folder written by 'hgloc prepare --depth'"
    )
    scene: str = option(help="scene name inside DATA")
    out: Path = option(parse=Path, help="output folder: view-NNNN.png, poses.txt, views.json")
    count: int = option(8, help="views to write (frames spread evenly over the split)")
    split: str = option("train", choices=("train", "test"), help="the split the frames come from")
    view_shift: float = option(0.1, help="largest camera displacement in metres")
    view_rot: float = option(5.0, help="largest camera rotation in degrees")
    seed: int = option(0, help="seed of the camera motions")


def _png(path: Path, image_chw: torch.Tensor) -> None:
    array = image_chw.permute(1, 2, 0).contiguous().numpy()
    atomic_write(path, lambda tmp: Image.fromarray(array).save(tmp, format="PNG"))


def write_views(config: ViewsConfig) -> list[Path]:
    """Write the views of ``config`` and return the files written (PNGs, then the lists).

    Raises:
        DataError: the scene is not prepared, or has no registered depth (the message names
            ``hgloc prepare --depth``).
        ValueError: ``count`` below 1, a negative ``view_shift``/``view_rot``.
    """
    if config.count < 1:
        raise ValueError(f"--count must be at least 1, got {config.count}")
    if config.view_shift < 0 or config.view_rot < 0:
        raise ValueError("--view-shift and --view-rot must be >= 0")
    ds = ShardDataset(config.data, config.scene, config.split, depth=True)
    ensure_dir(config.out, "output folder")
    views = NovelViews(ds.camera["K"], ds.camera["label_from_color"], ds.mean, fraction=1.0,
                       shift_m=config.view_shift, rot_deg=config.view_rot, min_valid=0.0)  # fmt: skip
    picks = np.linspace(0, len(ds) - 1, config.count).round().astype(int).tolist()
    samples = [ds[i] for i in picks]
    batch = {k: torch.stack([s[k] for s in samples]) for k in ("image", "depth", "q", "t")}
    gen = torch.Generator().manual_seed(config.seed)
    image, q, t, valid = views.warp(batch["image"], batch["depth"], batch["q"], batch["t"], gen)
    written, records, rows = [], [], []
    for n, s in enumerate(samples):
        name = f"view-{n:04d}.png"
        _png(config.out / name, image[n])
        written.append(config.out / name)
        records.append({"image": name, "q": q[n].tolist(), "t": t[n].tolist()})
        rows.append({"image": name, "seq": s["seq"], "frame": s["frame"],
                     "q": q[n].tolist(), "t": t[n].tolist(), "valid": float(valid[n])})  # fmt: skip
    write_poses(config.out / "poses.txt", records)
    text = json.dumps({"scene": config.scene, "split": config.split, "views": rows}, indent=2)
    atomic_write(config.out / "views.json", lambda tmp: tmp.write_text(text + "\n"))
    ds.close()
    return [*written, config.out / "poses.txt", config.out / "views.json"]
