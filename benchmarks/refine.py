"""Pose refinement (hgloc.refine) on genuine 7-Scenes frames: errors after, accepted share, time.

Each frame of a folder of consecutive 7-Scenes frames (``frame-XXXXXX.{color.png,
depth.png,pose.txt}``, e.g. ten redkitchen frames) is a query against the others at least
``--gap`` frames away, prepared as ``hgloc prepare --depth`` prepares a scene: colour
rescaled to the shards' size (smaller side ``--size``), the raw depth registered to the
colour camera at that size with the Kinect calibration, the labels the depth camera's poses
(``label_from_color = inv(COLOR_FROM_DEPTH)``). Coarse poses are the true pose moved by
``shift`` metres along a random direction and rotated by ``angle`` degrees about a random
axis (``--trials`` draws per query, seeded), for 0.1 m / 5, 0.25 m / 10 and 0.5 m / 20
degrees; printed per level and retrieval: median translation and rotation error after
refinement (rejected queries keep the coarse pose), the accepted share, median inliers and
seconds per query (CPU, one thread, query features included). ``--photometric`` also measures
a second stage, a photometric Gauss-Newton alignment of the query against its references'
strongest-gradient pixels (coarse to fine, Huber), after PnP.

    python -m benchmarks.refine --frames /path/redkitchen-10 [--json OUT.json]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from kornia.color import rgb_to_grayscale
from kornia.filters import gaussian_blur2d, spatial_gradient
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

from benchmarks import print_rows, write_json_report
from hgloc.data.augment import resize_smaller_side
from hgloc.data.images import decode_color, decode_depth
from hgloc.data.prepare.depth import manifest_block, register_to_shard
from hgloc.data.readers.sevenscenes.layout import parse_pose
from hgloc.geometry import matrix_to_pose, pose_to_matrix, rotation_error_deg, translation_error
from hgloc.refine import ReferenceSet, RefineConfig, Refiner, lift_keypoints
from hgloc.views import perturbation

#: The coarse pose errors measured, ``(metres, degrees)``; ``--levels 0.1:5,0.25:10`` picks others.
LEVELS = ((0.1, 5.0), (0.25, 10.0), (0.5, 20.0))


def parse_levels(text: str) -> list[tuple[float, float]]:
    """``"0.1:5,0.25:10"`` -> ``[(0.1, 5.0), (0.25, 10.0)]``."""
    return [tuple(float(v) for v in item.split(":")) for item in text.split(",") if item]


def load_frames(folder, size: int = 256, camera: str = "kinect") -> dict:
    """Return the frames of ``folder`` (searched recursively) as ``prepare --depth`` stores them.

    ``camera`` is ``prepare --depth-camera``'s: ``kinect`` for genuine 7-Scenes frames,
    ``synth`` for frames ``hgloc synth`` rendered (depth already in the colour camera).
    """
    paths = sorted(Path(folder).rglob("frame-*.color.png"))
    if not paths:
        raise SystemExit(f"{folder}: no frame-*.color.png")
    images, depths, poses = [], [], []
    for p in paths:
        stem = p.name[: -len(".color.png")]
        color = decode_color(p.read_bytes(), str(p))
        small = resize_smaller_side(color, size)
        raw = decode_depth((p.parent / f"{stem}.depth.png").read_bytes(), stem)
        depth = register_to_shard(raw, camera, tuple(color.shape[-2:]), tuple(small.shape[-2:]))
        images.append(small)
        depths.append(torch.from_numpy(depth.astype(np.float64) / 1000.0))
        poses.append(parse_pose((p.parent / f"{stem}.pose.txt").read_text(), stem))
    block = manifest_block(camera, tuple(color.shape[-2:]), tuple(small.shape[-2:]))
    k = block["intrinsics"]
    K = torch.tensor([[k["fx"], 0, k["cx"]], [0, k["fy"], k["cy"]], [0, 0, 1]], dtype=torch.float64)
    q, t = matrix_to_pose(torch.from_numpy(np.stack(poses)))
    return {
        "images": torch.stack(images),
        "depths": torch.stack(depths),
        "q": q,
        "t": t,
        "K": K,
        "label_from_color": torch.tensor(block["label_from_color"], dtype=torch.float64),
        "names": [p.name for p in paths],
    }


def coarse_poses(q, t, shift: float, angle: float, trials: int, seed: int = 0):
    """``(trials, R)`` lists of poses moved by ``shift`` m and ``angle`` degrees (camera frame)."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(trials):
        d = torch.randn(len(q), 3, generator=g, dtype=torch.float64)
        a = torch.randn(len(q), 3, generator=g, dtype=torch.float64)
        P = perturbation(
            shift * d / d.norm(dim=1, keepdim=True),
            np.radians(angle) * a / a.norm(dim=1, keepdim=True),
        )
        out.append(matrix_to_pose(pose_to_matrix(q, t) @ P))
    return out


def run_level(refs, data, config, shift, angle, trials, gap) -> dict:
    """Refine every frame from ``trials`` coarse poses; the row of one level."""
    q, t = data["q"], data["t"]
    t_err, r_err, accepted, inliers, seconds, cpu_seconds, reasons = [], [], 0, [], [], [], []
    for qc, tc in coarse_poses(q, t, shift, angle, trials):
        for i in range(len(q)):
            others = [j for j in range(len(q)) if abs(i - j) >= gap]
            refiner = Refiner(refs.subset(others), config)
            start, cpu = time.perf_counter(), time.process_time()
            res = refiner.refine(data["images"][i], qc[i], tc[i])
            seconds.append(time.perf_counter() - start)
            cpu_seconds.append(time.process_time() - cpu)
            t_err.append(float(translation_error(res.t, t[i])) * 100)
            r_err.append(float(rotation_error_deg(res.q, q[i])))
            accepted += res.accepted
            inliers.append(res.inliers)
            reasons.append(res.reason)
    n = len(t_err)
    return {
        "coarse": f"{shift:g} m / {angle:g} deg",
        "retrieval": config.retrieval,
        "queries": n,
        "median_cm": statistics.median(t_err),
        "median_deg": statistics.median(r_err),
        "accepted": accepted / n,
        "inliers": statistics.median(inliers),
        "s_per_query": statistics.median(seconds),
        "cpu_s_per_query": statistics.median(cpu_seconds),
        "reasons": {r: reasons.count(r) for r in sorted(set(reasons))},
    }


# -- the second stage measured: photometric Gauss-Newton after PnP (not part of hgloc.refine) --


def _blurred_gray(images, sigma: float) -> torch.Tensor:
    k = int(4 * sigma) | 1
    return gaussian_blur2d(rgb_to_grayscale(images.double() / 255), (k, k), (sigma, sigma))


def _photo_points(data, j: int, gray, n: int = 4000):
    """World points of reference ``j``'s ``n`` strongest-gradient pixels off holes and depth edges."""
    z = data["depths"][j].double()
    H, W = z.shape
    mag = spatial_gradient(gray[j : j + 1])[0, 0].norm(dim=0)
    _, ok = lift_keypoints(
        torch.stack(torch.meshgrid(torch.arange(W), torch.arange(H), indexing="xy"), -1)
        .reshape(-1, 2)
        .double(),
        z,
        data["K"],
    )
    idx = torch.topk(torch.where(ok, mag.flatten(), 0.0), n).indices
    uv = torch.stack([idx % W, idx // W], 1).double()
    cam, _ = lift_keypoints(uv, z, data["K"])
    world_from_color = pose_to_matrix(data["q"][j], data["t"][j]) @ data["label_from_color"]
    return cam @ world_from_color[:3, :3].T + world_from_color[:3, 3], gray[j, 0].flatten()[idx]


def _sample(img, uv):
    H, W = img.shape[-2:]
    grid = torch.stack([2 * uv[:, 0] / (W - 1) - 1, 2 * uv[:, 1] / (H - 1) - 1], 1)[None, None]
    return F.grid_sample(img, grid, mode="bilinear", align_corners=True, padding_mode="border")[
        0, :, 0
    ]


def _gauss_newton_step(cam_from_world, points, values, image, grad, K):
    """One robust (Huber) Gauss-Newton update of ``cam_from_world`` on photometric residuals."""
    cam = points @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    x, y, z = cam.unbind(1)
    fx, fy = K[0, 0], K[1, 1]
    uv = torch.stack([fx * x / z + K[0, 2], fy * y / z + K[1, 2]], 1)
    H, W = image.shape[-2:]
    inside = (uv[:, 0] > 1) & (uv[:, 0] < W - 2) & (uv[:, 1] > 1) & (uv[:, 1] < H - 2) & (z > 0.1)
    r = _sample(image, uv)[0] - values
    r = (r - r[inside].mean())[inside]  # one brightness offset over all references
    gx, gy = _sample(grad, uv)
    zero = torch.zeros_like(z)
    dI = gx[:, None] * torch.stack([fx / z, zero, -fx * x / z**2], 1) + gy[:, None] * torch.stack(
        [zero, fy / z, -fy * y / z**2], 1
    )
    J = torch.cat([dI, torch.cross(cam, dI, dim=1)], 1)[inside]  # d r / d (v, w), left update
    k = 1.345 * 1.4826 * r.abs().median()
    w = torch.where(r.abs() <= k, 1.0, k / r.abs())
    A = J.T @ (w[:, None] * J)
    d = -torch.linalg.solve(A + 1e-6 * torch.diag(torch.diagonal(A)), J.T @ (w * r))
    step = torch.eye(4, dtype=torch.float64)
    step[:3, :3] = axis_angle_to_rotation_matrix(d[None, 3:])[0]
    step[:3, 3] = d[:3]
    return step @ cam_from_world


def photometric(data, i: int, q, t, references: list[int], iterations: int = 8):
    """Refine query ``i``'s ``(q, t)`` against ``references`` photometrically, coarse to fine."""
    L = data["label_from_color"]
    cam_from_world = torch.linalg.inv(pose_to_matrix(q, t) @ L)
    for sigma in (2.0, 1.0):
        gray = _blurred_gray(data["images"], sigma)
        pts, vals = zip(*[_photo_points(data, j, gray) for j in references])
        pts, vals = torch.cat(pts), torch.cat(vals)
        grad = spatial_gradient(gray[i : i + 1])[0]  # d/du, d/dv per pixel (normalised Sobel)
        for _ in range(iterations):
            cam_from_world = _gauss_newton_step(
                cam_from_world, pts, vals, gray[i : i + 1], grad, data["K"]
            )
    return matrix_to_pose(torch.linalg.inv(cam_from_world) @ torch.linalg.inv(L))


def photometric_rows(refs, data, trials: int, gap: int) -> list[dict]:
    """PnP alone against PnP then :func:`photometric`, from coarse poses 0.25 m / 10 deg off."""
    q, t = data["q"], data["t"]
    errors = {"pnp": ([], []), "pnp + photometric": ([], [])}
    seconds = []
    for qc, tc in coarse_poses(q, t, 0.25, 10.0, trials):
        for i in range(len(q)):
            others = [j for j in range(len(q)) if abs(i - j) >= gap]
            res = Refiner(refs.subset(others), RefineConfig()).refine(
                data["images"][i], qc[i], tc[i]
            )
            start = time.process_time()
            q2, t2 = photometric(data, i, res.q, res.t, [others[k] for k in res.references])
            seconds.append(time.process_time() - start)
            for name, (qq, tt) in (("pnp", (res.q, res.t)), ("pnp + photometric", (q2, t2))):
                errors[name][0].append(float(translation_error(tt, t[i])) * 100)
                errors[name][1].append(float(rotation_error_deg(qq, q[i])))
    return [
        {
            "stage": name,
            "queries": len(te),
            "median_cm": statistics.median(te),
            "median_deg": statistics.median(re_),
            "extra_cpu_s": statistics.median(seconds) * (name != "pnp"),
        }
        for name, (te, re_) in errors.items()
    ]


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    parser.add_argument("--frames", required=True, help="folder of consecutive 7-Scenes frames")
    parser.add_argument(
        "--depth-camera",
        default="kinect",
        choices=("kinect", "synth"),
        help="kinect: genuine 7-Scenes frames; synth: frames hgloc synth rendered",
    )
    parser.add_argument("--size", type=int, default=256, help="smaller side of the shards")
    parser.add_argument("--max-keypoints", type=int, default=1000, help="SIFT features per image")
    parser.add_argument(
        "--gap", type=int, default=4, help="fewest frames between query and reference"
    )
    parser.add_argument("--trials", type=int, default=3, help="coarse poses per query and level")
    parser.add_argument(
        "--retrieval", default="frustum,distance", help="comma-separated retrievals"
    )
    parser.add_argument(
        "--min-inliers", type=int, default=RefineConfig.min_inliers, help="acceptance"
    )
    parser.add_argument(
        "--levels",
        type=parse_levels,
        default=list(LEVELS),
        help="coarse pose errors, metres:degrees, comma-separated (0.1:5,0.25:10,0.5:20)",
    )
    parser.add_argument(
        "--photometric",
        action="store_true",
        help="also measure a photometric Gauss-Newton stage after PnP (0.25 m / 10 deg)",
    )
    parser.add_argument("--json", help="also write the rows to this JSON file")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    data = load_frames(args.frames, args.size, args.depth_camera)
    start, cpu = time.perf_counter(), time.process_time()
    refs = ReferenceSet.from_frames(
        data["images"],
        data["depths"],
        data["q"],
        data["t"],
        data["K"],
        data["label_from_color"],
        max_keypoints=args.max_keypoints,
    )
    per_frame = (time.perf_counter() - start) / len(refs)
    cpu_frame = (time.process_time() - cpu) / len(refs)
    print(
        f"{len(refs)} frames {tuple(data['images'].shape[-2:])}, reference features "
        f"{per_frame:.2f} s/frame ({cpu_frame:.2f} CPU s), {refs.keypoint_counts().mean():.0f} lifted keypoints/frame"
    )
    rows = []
    for shift, angle in args.levels:
        for retrieval in args.retrieval.split(","):
            config = RefineConfig(retrieval=retrieval, min_inliers=args.min_inliers)
            rows.append(run_level(refs, data, config, shift, angle, args.trials, args.gap))
    print_rows(
        rows,
        [
            ("coarse", "coarse", "16s"),
            ("retrieval", "retrieval", "9s"),
            ("queries", "queries", "7d"),
            ("median cm", "median_cm", "9.2f"),
            ("median deg", "median_deg", "10.2f"),
            ("accepted", "accepted", "8.2f"),
            ("inliers", "inliers", "7.0f"),
            ("s/query", "s_per_query", "7.2f"),
            ("cpu s", "cpu_s_per_query", "5.2f"),
        ],
    )
    report = {"frames": data["names"], "rows": rows, "argv": vars(args)}
    if args.photometric:
        report["photometric"] = photometric_rows(refs, data, args.trials, args.gap)
        print_rows(
            report["photometric"],
            [
                ("stage", "stage", "18s"),
                ("queries", "queries", "7d"),
                ("median cm", "median_cm", "9.2f"),
                ("median deg", "median_deg", "10.2f"),
                ("extra cpu s", "extra_cpu_s", "11.2f"),
            ],
        )
    if args.json:
        write_json_report(args.json, report)
    return rows


if __name__ == "__main__":
    main()
