"""Novel views from RGB-D (hgloc.views): how right they are, and what they cost.

Three measurements, each printed as a ratio against its baseline:

1. **Synthetic, where the truth is known.** Frames of the synthetic room rendered along a
   camera path; frame A is warped to the pose of frame B (``gap`` frames later) and compared
   with the renderer's own frame B: the mean absolute colour error over the warped view's
   valid pixels, against the error of frame A itself on the same pixels (what training on
   A would see if it were labelled with B's pose). The ratio is the point: well below 1.
2. **Genuine 7-Scenes frames** (``--frames DIR``: consecutive ``frame-XXXXXX.{color.png,
   depth.png,pose.txt}`` of one sequence, e.g. ten redkitchen frames): each frame warped to
   its neighbours' poses and compared with the real neighbour, with the depth registered to
   the colour camera (``register_depth`` with the Kinect calibration, colour-camera poses)
   and without (the raw depth taken as the colour camera's, the depth camera's poses: what a
   naive pipeline does). The registration must measurably help.
3. **Cost**: ``warp_view`` throughput on a training-sized batch (CPU here; ``--device cuda``
   on a GPU), beside the images/s of a training step measured by ``benchmarks.train_step``.

    python -m benchmarks.novel_views [--frames PATH/redkitchen-10/seq-01] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from benchmarks import print_rows, write_json_report
from hgloc.data.images import decode_color, decode_depth
from hgloc.data.readers.sevenscenes.layout import (
    COLOR_FROM_DEPTH,
    COLOR_INTRINSICS,
    DEPTH_INTRINSICS,
    parse_pose,
)
from hgloc.synth.render import INVALID_DEPTH, intrinsics_matrix, render_frames
from hgloc.synth.trajectories import trajectory
from hgloc.views import random_perturbation, register_depth, warp_view


def _depth_m(depth_mm: torch.Tensor) -> torch.Tensor:
    d = depth_mm.double()
    return torch.where((depth_mm == 0) | (depth_mm == INVALID_DEPTH), 0.0, d / 1000.0).float()


def _errors(warped, valid, target, source) -> tuple[float, float, float]:
    """(mean |warped - target|, mean |source - target|, valid fraction) on valid pixels, 0..255."""
    m = valid.expand_as(target)
    if not bool(m.any()):
        return float("nan"), float("nan"), 0.0
    warp_err = (warped - target).abs()[m].mean().item() * 255
    same_err = (source - target).abs()[m].mean().item() * 255
    return warp_err, same_err, valid.float().mean().item()


def synthetic(gaps=(1, 3, 6), size=(120, 160), frames: int = 40) -> list[dict]:
    """Warp synthetic frames A -> B and compare with the rendered B."""
    poses = trajectory(1, frames=frames, seed=0)
    rgb, depth_mm = render_frames(poses, image_size=size)
    image = rgb.float() / 255
    depth = _depth_m(depth_mm)[:, None]
    K = intrinsics_matrix(size).float()
    rows = []
    for gap in gaps:
        a = torch.arange(0, frames - gap, max(1, gap))
        b = a + gap
        dst_from_src = (torch.linalg.inv(poses[b]) @ poses[a]).float()
        warped, valid = warp_view(image[a], depth[a], K.expand(len(a), 3, 3), dst_from_src)
        w, s, v = _errors(warped, valid, image[b], image[a])
        rows.append(
            {
                "case": f"synthetic, gap {gap}",
                "pairs": len(a),
                "warp_err": w,
                "frame_a_err": s,
                "ratio": w / s,
                "valid": v,
            }
        )
    return rows


def _read_frames(folder: Path):
    stems = sorted(p.name[: -len(".color.png")] for p in folder.glob("frame-*.color.png"))
    if len(stems) < 2:
        raise SystemExit(f"{folder}: needs at least two frame-XXXXXX.color.png with depth and pose")
    color = torch.stack([decode_color((folder / f"{s}.color.png").read_bytes()) for s in stems])
    depth = torch.stack(
        [
            torch.from_numpy(decode_depth((folder / f"{s}.depth.png").read_bytes()).astype("int32"))
            for s in stems
        ]
    )
    pose = torch.stack(
        [torch.from_numpy(parse_pose((folder / f"{s}.pose.txt").read_text())) for s in stems]
    ).double()
    return color.float() / 255, depth, pose


def _K(k: dict, n: int) -> torch.Tensor:
    K = torch.tensor([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1.0]])
    return K.expand(n, 3, 3)


def genuine(folder: Path, gaps=(1, 2, 3)) -> list[dict]:
    """Warp genuine 7-Scenes frames to their neighbours, with and without registration."""
    image, depth_mm, world_from_depth = _read_frames(folder)
    n, (h, w) = len(image), image.shape[-2:]
    raw = torch.where((depth_mm == 0) | (depth_mm == 65535), 0.0, depth_mm / 1000.0).float()[
        :, None
    ]
    color_from_depth = torch.tensor(COLOR_FROM_DEPTH, dtype=torch.float64)
    registered = register_depth(
        raw,
        _K(DEPTH_INTRINSICS, n),
        _K(COLOR_INTRINSICS, n),
        color_from_depth.float().expand(n, 4, 4),
        (h, w),
    )
    world_from_color = world_from_depth @ torch.linalg.inv(color_from_depth)
    K = _K(COLOR_INTRINSICS, n)
    rows = []
    for gap in gaps:
        a = torch.arange(0, n - gap)
        b = a + gap
        views = {}
        for name, depth, poses in (
            ("registered", registered, world_from_color),
            ("raw depth as colour", raw, world_from_depth),
        ):
            dst_from_src = (torch.linalg.inv(poses[b]) @ poses[a]).float()
            views[name] = warp_view(image[a], depth[a], K[a], dst_from_src)
        # Both on the pixels valid in both views, so that neither wins by choosing its pixels.
        both = views["registered"][1] & views["raw depth as colour"][1]
        for name, (warped, valid) in views.items():
            e_w, e_s, _ = _errors(warped, both, image[b], image[a])
            rows.append(
                {
                    "case": f"genuine, gap {gap}, {name}",
                    "pairs": len(a),
                    "warp_err": e_w,
                    "frame_a_err": e_s,
                    "ratio": e_w / e_s,
                    "valid": valid.float().mean().item(),
                }
            )
    return rows


def cost(device: str, batch: int = 40, size=(256, 341), repeats: int = 3) -> list[dict]:
    """Seconds and views/s of warp_view on a training-sized batch."""
    dev = torch.device(device)
    gen = torch.Generator().manual_seed(0)
    image = torch.rand(batch, 3, *size, generator=gen).to(dev)
    depth = (1.0 + torch.rand(batch, 1, *size, generator=gen)).to(dev)
    K = intrinsics_matrix(size).float().expand(batch, 3, 3).to(dev)
    motion = random_perturbation(gen, batch, 0.1, 5.0).to(dev)
    best = float("inf")
    for _ in range(repeats + 1):
        if dev.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        warp_view(image, depth, K, motion)
        if dev.type == "cuda":
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - start)
    return [
        {
            "case": f"warp_view {batch}x3x{size[0]}x{size[1]} on {device}",
            "seconds": best,
            "views_per_s": batch / best,
        }
    ]


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=Path, help="a folder of consecutive genuine 7-Scenes frames")
    p.add_argument("--device", default="cpu", help="device of the cost measurement")
    p.add_argument("--json", type=Path, help="write the numbers to this JSON file")
    p.add_argument("--skip-cost", action="store_true", help="leave out the cost measurement")
    args = p.parse_args(argv)
    torch.manual_seed(0)
    report = {"synthetic": synthetic()}
    if args.frames is not None:
        report["genuine"] = genuine(args.frames)
    report["cost"] = [] if args.skip_cost else cost(args.device)
    columns = [
        ("case", "case", "34s"),
        ("pairs", "pairs", "5d"),
        ("warped", "warp_err", "7.2f"),
        ("frame A", "frame_a_err", "7.2f"),
        ("ratio", "ratio", "6.3f"),
        ("valid", "valid", "6.3f"),
    ]
    print("mean absolute colour error (0..255) on the warped view's valid pixels:")
    print_rows(report["synthetic"] + report.get("genuine", []), columns)
    if report["cost"]:
        print_rows(
            report["cost"],
            [
                ("case", "case", "40s"),
                ("seconds", "seconds", "8.3f"),
                ("views/s", "views_per_s", "8.1f"),
            ],
        )
    if args.json:
        write_json_report(args.json, report)
    return report


if __name__ == "__main__":
    main()
