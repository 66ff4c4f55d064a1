"""``make bench``: the loader, prepare, model, train-step and Table 1 budget benchmarks, then one summary table.

Sizes are chosen to finish in a few minutes on a 2-core CPU; pass ``--full`` for the
benchmarks' own defaults (larger batches, more iterations).
"""

from __future__ import annotations

import argparse
import platform

import torch

from benchmarks import loader, model, prepare, table1_budget, train_step


def main(argv=None) -> None:
    p = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    p.add_argument("--full", action="store_true", help="use each benchmark's default sizes")
    a = p.parse_args(argv)
    quick = not a.full
    threads = torch.get_num_threads()
    summary = []
    for r in loader.main(["--frames", "120", "--epochs", "1"] if quick else []):
        summary.append(
            (
                "loader",
                r["method"],
                f"{r['images_per_s']:.1f} img/s",
                f"{r['ratio_vs_png']:.1f}x vs PNG+torchvision",
            )
        )
    for r in prepare.main(["--frames", "80"] if quick else []):
        summary.append(
            (
                "prepare",
                r["method"],
                f"{r['frames_per_s']:.1f} frames/s",
                f"{r['ratio_vs_decode']:.2f}x vs decode only",
            )
        )
    torch.set_num_threads(threads)  # the loader and prepare benchmarks pin 1 thread
    for r in model.main(["--batch", "2", "--iters", "3", "--warmup", "1"] if quick else []):
        summary.append(
            (
                "model fwd+bwd",
                r["model"],
                f"{r['images_per_s']:.2f} img/s",
                f"{r['ratio']:.2f}x vs torchvision resnet34",
            )
        )
    for r in train_step.main(
        ["--head", "spp", "--size", "128", "--batch", "8", "--iters", "3"] if quick else []
    ):
        summary.append(
            (
                "train step",
                r["variant"],
                f"{r['images_per_s']:.2f} img/s",
                f"{r['ratio']:.2f}x vs default Adam",
            )
        )
    budget = table1_budget.main(["--quick"] if quick else [])
    before, after = budget["projection"][0], budget["projection"][-1]
    for r in (before, after):
        summary.append(
            (
                "table1 budget",
                f"last.pt {r['last.pt']}, jobs {r['jobs']}",
                f"{r['total'] / 3600:.2f} h projected",
                f"checkpoints {100 * r['checkpoint_share']:.1f}% of the time",
            )
        )
    device = torch.cuda.get_device_name() if torch.cuda.is_available() else "no GPU"
    print(
        f"\n## summary ({platform.machine()}, {torch.get_num_threads()} threads, {device}, torch {torch.__version__})\n"
    )
    print("| benchmark | what | throughput | ratio |")
    print("| --- | --- | ---: | --- |")
    for row in summary:
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
