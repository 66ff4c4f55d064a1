"""Training-step throughput: augmentation + forward + backward + Adam step, against variants.

Compares, on the same model, batch and device: Adam's default (foreach) implementation (the
baseline), the fused Adam kernel hgloc uses, and on CUDA also bf16 autocast with
channels_last (hgloc's CUDA default). Prints images/s and the ratio to the baseline.

    python -m benchmarks.train_step [--model hourglasssum-pose] [--head spp] [--size 224] [--batch 8]
"""

from __future__ import annotations

import argparse
import time
from contextlib import nullcontext

import torch

from benchmarks import print_rows
from hgloc.data.augment import TrainAugment
from hgloc.losses import PoseLoss
from hgloc.models import build_model


def _variants(device: torch.device) -> list[dict]:
    rows = [
        {
            "variant": "adam default (baseline)",
            "fused": False,
            "bf16": False,
            "channels_last": False,
        },
        {"variant": "adam fused", "fused": True, "bf16": False, "channels_last": False},
    ]
    if device.type == "cuda":
        rows.append(
            {
                "variant": "adam fused + bf16 + channels_last",
                "fused": True,
                "bf16": True,
                "channels_last": True,
            }
        )
    return rows


def _step_seconds(model, opt, augment, loss_fn, batch, *, v: dict, device) -> float:
    images_u8, q, t = batch
    if device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    x = augment(images_u8)
    if v["channels_last"]:
        x = x.contiguous(memory_format=torch.channels_last)
    ctx = torch.autocast(device.type, dtype=torch.bfloat16) if v["bf16"] else nullcontext()
    with ctx:
        q_pred, t_pred = model(x)
    loss, _ = loss_fn(q_pred.float(), t_pred.float(), q, t)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return time.perf_counter() - start


def run(
    model_name: str, options: dict, size: int, batch: int, *, device: str, iters: int, warmup: int
) -> list[dict]:
    """Return one row per variant with ``images_per_s`` and ``ratio`` (to the baseline)."""
    dev = torch.device(device)
    g = torch.Generator().manual_seed(0)
    side = round(size * 256 / 224)
    images = torch.randint(
        0, 256, (batch, 3, side, round(side * 4 / 3)), generator=g, dtype=torch.uint8
    ).to(dev)
    q = torch.nn.functional.normalize(torch.randn(batch, 4, generator=g), dim=-1).to(dev)
    t = torch.randn(batch, 3, generator=g).to(dev)
    augment = TrainAugment((size, size), (0.5, 0.5, 0.5), (0.25, 0.25, 0.25)).to(dev)
    rows = []
    for v in _variants(dev):
        torch.manual_seed(0)
        model = build_model(model_name, weights=None, input_size=(size, size), **options).to(dev)
        if v["channels_last"]:
            model = model.to(memory_format=torch.channels_last)
        opt = torch.optim.Adam(
            model.parameters(), lr=1e-4, betas=(0.9, 0.99), weight_decay=1e-5, fused=v["fused"]
        )
        best = float("inf")
        for i in range(warmup + iters):
            s = _step_seconds(model, opt, augment, PoseLoss(3.0), (images, q, t), v=v, device=dev)
            if i >= warmup:
                best = min(best, s)
        rows.append({**v, "model": model_name, "images_per_s": batch / best})
        del model, opt
    for r in rows:
        r["ratio"] = r["images_per_s"] / rows[0]["images_per_s"]
    return rows


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(
        allow_abbrev=False,
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--model", default="hourglasssum-pose", help="preset")
    p.add_argument(
        "--head", default="conv", choices=["conv", "spp"], help="head (conv = the paper's 205M FC)"
    )
    p.add_argument("--size", type=int, default=224, help="crop side (multiple of 32)")
    p.add_argument("--batch", type=int, default=8, help="batch size")
    p.add_argument(
        "--device", default="cuda" if torch.cuda.is_available() else "cpu", help="device"
    )
    p.add_argument("--iters", type=int, default=5, help="timed steps (the fastest counts)")
    p.add_argument("--warmup", type=int, default=2, help="untimed steps")
    a = p.parse_args(argv)
    rows = run(
        a.model, {"head": a.head}, a.size, a.batch, device=a.device, iters=a.iters, warmup=a.warmup
    )
    print(f"train step ({a.model}, head {a.head}), batch {a.batch}, {a.size}x{a.size}, {a.device}")
    print_rows(
        rows,
        [
            ("variant", "variant", "36s"),
            ("images/s", "images_per_s", "9.2f"),
            ("ratio", "ratio", "6.2fx"),
        ],
    )
    return rows


if __name__ == "__main__":
    main()
