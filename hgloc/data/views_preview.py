"""``hgloc views``: warped views of a prepared scene written as PNGs with their poses, to look at.

``hgloc views DATA --scene S --out DIR --count K`` takes ``K`` frames spread evenly over a
split of a scene prepared with ``--depth``, moves each camera as ``hgloc train
--novel-views`` does (:class:`hgloc.data.novel_views.NovelViews`, the same
``--view-shift``/``--view-rot``, checked by the same
:func:`~hgloc.data.novel_views.check_view_motion`), and writes ``DIR/view-NNNN.png`` (the
warped view at the stored size; invalid pixels in the scene mean), ``DIR/poses.txt`` (their
moved cameras' poses as a pose list, ``name qw qx qy qz tx ty tz``, camera-to-world, the
labels' convention: :mod:`hgloc.data.readers.posefile`) and ``DIR/views.json`` (per view: the
source frame, its pose, the valid fraction).

``K`` is at most :data:`MAX_VIEWS`; frames are warped :data:`CHUNK` at a time, so memory does
not grow with ``K``. Every file is recorded in the folder's record of what hgloc wrote
(:mod:`hgloc.core.ownership`): any of these names that hgloc did not write (or that was edited since)
is refused before any work, every one named, and a rerun with a smaller ``K`` deletes its own
old ``view-NNNN.png`` beyond the new ones (only those the record lists unchanged), so no stale
view sits beside a shorter ``poses.txt``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from hgloc.core.atomic import atomic_write, ensure_dir, remove_stale_temps
from hgloc.core.options import option
from hgloc.core.ownership import (
    check_owned,
    read_record,
    record_outputs,
    remove_recorded,
    write_recorded,
)
from hgloc.data.novel_views import NovelViews, check_view_motion
from hgloc.data.readers.posefile import write_poses
from hgloc.data.shards import ShardDataset

__all__ = ["CHUNK", "MAX_VIEWS", "ViewsConfig", "write_views"]

#: The most views one run writes (``--count``): 100,000,000 once grew past 8 GB.
MAX_VIEWS = 10_000
#: Frames read and warped at a time.
CHUNK = 64
_VIEW_NAME = re.compile(r"^view-\d{4}\.png$")
_WHAT = "a file hgloc views wrote"


@dataclass(frozen=True)
class ViewsConfig:
    """``hgloc views``' options."""

    data: Path = option(
        positional=True, parse=Path, help="folder written by 'hgloc prepare --depth'"
    )
    scene: str = option(help="scene name inside DATA")
    out: Path = option(parse=Path, help="output folder: view-NNNN.png, poses.txt, views.json")
    count: int = option(
        8, help=f"views to write, 1 to {MAX_VIEWS} (frames spread evenly over the split)"
    )
    split: str = option("train", choices=("train", "test"), help="the split the frames come from")
    view_shift: float = option(0.1, help="largest camera displacement in metres")
    view_rot: float = option(5.0, help="largest camera rotation in degrees")
    seed: int = option(0, help="seed of the camera motions")


def _png(path: Path, image_chw: torch.Tensor) -> None:
    array = image_chw.permute(1, 2, 0).contiguous().numpy()
    # The folder's stale temporary files were removed once, before the first view.
    atomic_write(path, lambda tmp: Image.fromarray(array).save(tmp, format="PNG"), sweep=False)


def _check_options(config: ViewsConfig) -> None:
    """Refuse a ``--count`` outside 1 to :data:`MAX_VIEWS` and a bad ``--view-*`` (exit 2)."""
    count = config.count
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f"--count must be at least 1, got {count}")
    if count > MAX_VIEWS:
        raise ValueError(f"--count must be at most {MAX_VIEWS}, got {count}")
    check_view_motion(config.view_shift, config.view_rot)


def _write_chunk(out: Path, ds, views: NovelViews, picks: list[int], first: int, gen) -> list:
    """Warp and write the views of frames ``picks`` (numbered from ``first``); return their rows."""
    samples = [ds[i] for i in picks]
    batch = {k: torch.stack([s[k] for s in samples]) for k in ("image", "depth", "q", "t")}
    image, q, t, valid = views.warp(batch["image"], batch["depth"], batch["q"], batch["t"], gen)
    rows = []
    for j, s in enumerate(samples):
        name = f"view-{first + j:04d}.png"
        _png(out / name, image[j])
        rows.append(
            {
                "image": name,
                "seq": s["seq"],
                "frame": s["frame"],
                "q": q[j].tolist(),
                "t": t[j].tolist(),
                "valid": float(valid[j]),
            }
        )
    record_outputs([out / r["image"] for r in rows])
    return rows


def write_views(config: ViewsConfig) -> list[Path]:
    """Write the views of ``config`` and return the files written (PNGs, then the lists).

    Args:
        config: ``hgloc views``' options (the prepared scene, ``--out``, ``--count``, the
            camera motion's bounds and seed).

    Raises:
        DataError: the scene is not prepared, or has no registered depth (the message names
            ``hgloc prepare --depth``).
        HglocError: ``--out`` cannot be a folder, or holds files of these names that hgloc
            did not write (every one named; nothing is written then).
        ValueError: ``count`` outside 1 to :data:`MAX_VIEWS`; ``view_shift``/``view_rot``
            not finite or outside their bounds (:func:`~hgloc.data.novel_views.check_view_motion`).
    """
    _check_options(config)
    out = Path(config.out)
    pngs = [out / f"view-{n:04d}.png" for n in range(config.count)]
    ensure_dir(out, "--out folder", create=False)
    check_owned([*pngs, out / "poses.txt", out / "views.json"], what=_WHAT)
    stale = [
        out / n for n in read_record(out) if _VIEW_NAME.match(n) and int(n[5:9]) >= config.count
    ]
    ds = ShardDataset(config.data, config.scene, config.split, depth=True)
    try:
        ensure_dir(out, "--out folder")
        remove_stale_temps(out)  # once for all the views (what a killed run left)
        views = NovelViews(
            ds.camera["K"],
            ds.camera["label_from_color"],
            ds.mean,
            fraction=1.0,
            shift_m=config.view_shift,
            rot_deg=config.view_rot,
            min_valid=0.0,
        )
        picks = np.linspace(0, len(ds) - 1, config.count).round().astype(int).tolist()
        gen = torch.Generator().manual_seed(config.seed)
        rows = []
        for first in range(0, len(picks), CHUNK):
            rows += _write_chunk(out, ds, views, picks[first : first + CHUNK], first, gen)
    finally:
        ds.close()
    records = [{"image": r["image"], "q": r["q"], "t": r["t"]} for r in rows]
    write_poses(out / "poses.txt", records)
    record_outputs([out / "poses.txt"])
    text = json.dumps({"scene": config.scene, "split": config.split, "views": rows}, indent=2)
    write_recorded(out / "views.json", lambda tmp: tmp.write_text(text + "\n"), what=_WHAT)
    remove_recorded(stale)  # this run's own older views beyond --count
    return [*pngs, out / "poses.txt", out / "views.json"]
