"""Training throughput of each model preset against plain torchvision ResNet34.

Measures forward + backward images/s (train mode, random weights, a sum-of-squares loss; the
models take turns and each keeps its fastest of ``--iters`` steps) and forward GFLOPs per
image (``torch.utils.flop_counter.FlopCounterMode``), and prints a table with each model's
ratio to ``torchvision.models.resnet34`` (with its fc) at the same batch and input size::

    .venv/bin/python -m benchmarks.model --batch 8 --size 224 --device cpu --iters 10
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode
from torchvision.models import resnet34

from hgloc.models import count_parameters, model_from_config

BASELINE = "torchvision resnet34"


def _cases(size: int) -> list[tuple[str, Callable[[], nn.Module]]]:
    def preset(name: str, **options) -> Callable[[], nn.Module]:
        return lambda: model_from_config({"name": name, "input_size": (size, size), **options})

    return [
        (BASELINE, lambda: resnet34(weights=None)),
        ("resnet34-pose", preset("resnet34-pose")),
        ("hourglass-pose", preset("hourglass-pose")),
        ("hourglasssum-pose", preset("hourglasssum-pose")),
        ("hourglasssum-pose head=spp", preset("hourglasssum-pose", head="spp")),
    ]


def _loss(output) -> torch.Tensor:
    outputs = output if isinstance(output, tuple) else (output,)
    return sum(o.float().square().mean() for o in outputs)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def forward_gflops(model: nn.Module, images: torch.Tensor) -> float:
    """Return the forward GFLOPs per image of ``model`` (eval mode, no grad)."""
    model.eval()
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(images)
    return counter.get_total_flops() / images.shape[0] / 1e9


def train_step_seconds(model: nn.Module, images: torch.Tensor) -> float:
    """Return the wall time of one forward + backward step of ``model`` (train mode)."""
    model.train()
    _sync(images.device)
    start = time.perf_counter()
    model.zero_grad(set_to_none=True)
    _loss(model(images)).backward()
    _sync(images.device)
    return time.perf_counter() - start


def run(
    batch: int = 8,
    size: int = 224,
    device: str = "cpu",
    iters: int = 10,
    warmup: int = 2,
    channels_last: bool = False,
) -> list[dict]:
    """Benchmark every case; return one row per model (baseline first) with its ratio.

    The models take turns, one step each per round, and each keeps its fastest timed step
    (timeit's habit), so that load from other processes on a shared machine hits all of them
    alike instead of skewing the ratios.
    """
    dev = torch.device(device)
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    generator = torch.Generator().manual_seed(0)
    images = torch.randn(batch, 3, size, size, generator=generator)
    images = images.to(dev).contiguous(memory_format=fmt)
    models, rows = [], []
    for label, factory in _cases(size):
        torch.manual_seed(0)
        model = factory().to(dev, memory_format=fmt)
        models.append(model)
        rows.append(
            {
                "model": label,
                "parameters": count_parameters(model),
                "gflops_per_image": forward_gflops(model, images),
            }
        )
    best = [float("inf")] * len(models)
    for step in range(warmup + iters):
        for i, model in enumerate(models):
            seconds = train_step_seconds(model, images)
            if step >= warmup:
                best[i] = min(best[i], seconds)
    for row, seconds in zip(rows, best):
        row["images_per_s"] = batch / seconds
    for row in rows:
        row["ratio"] = row["images_per_s"] / rows[0]["images_per_s"]
    return rows


def format_table(rows: Sequence[dict]) -> str:
    """Return ``rows`` as an aligned text table."""
    lines = [f"{'model':<28} {'params (M)':>11} {'GFLOPs/img':>11} {'img/s':>9} {'ratio':>7}"]
    for r in rows:
        lines.append(
            f"{r['model']:<28} {r['parameters'] / 1e6:>11.1f} {r['gflops_per_image']:>11.2f} "
            f"{r['images_per_s']:>9.2f} {r['ratio']:>7.2f}"
        )
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> list[dict]:
    """Parse ``argv``, run the benchmark, print the table and return its rows."""
    parser = argparse.ArgumentParser(
        allow_abbrev=False,
        prog="python -m benchmarks.model",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--batch", type=int, default=8, help="images per step (>1: BatchNorm1d)")
    parser.add_argument("--size", type=int, default=224, help="square input side, multiple of 32")
    parser.add_argument("--device", default="cpu", help="torch device, e.g. cpu or cuda")
    parser.add_argument("--iters", type=int, default=10, help="timed steps (the fastest counts)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps before timing")
    parser.add_argument("--channels-last", action="store_true", help="use channels_last memory")
    args = parser.parse_args(argv)
    rows = run(args.batch, args.size, args.device, args.iters, args.warmup, args.channels_last)
    print(
        f"forward+backward, batch {args.batch}, {args.size}x{args.size}, {args.device}, "
        f"{args.iters} iters{' channels_last' if args.channels_last else ''}; "
        f"ratio = img/s relative to {BASELINE}"
    )
    print(format_table(rows))
    return rows


if __name__ == "__main__":
    main()
