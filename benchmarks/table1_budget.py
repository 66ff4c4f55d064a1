"""Table 1 time budget: measure this machine, then project the paper's whole Table 1 on it.

Measures, with the trainer's own code, for the paper's models (hourglass-pose and
hourglasssum-pose, conv head, ~230M parameters) at batch 40 and 224x224 crops:

- **training step** images/s: augmentation on the device, forward, loss, backward, fused
  Adam (on CUDA channels_last and the recipe's precision, default tf32), the batch already
  on the device: compute only;
- **loader** images/s per DataLoader worker: shuffled uint8 batches from shards of
  640x480 frames prepared at smaller side 256 (what a GPU run's workers do);
- **checkpoint** write seconds: the resumable ``last.pt`` (weights + Adam state, 2.76 GB for
  the paper's model) and the lean ``final.pt``, written atomically and fsynced by
  ``hgloc.training.train`` itself, plus the device-to-host snapshot a background writer would need;
- **evaluation** images/s (centre crops, float32, ``hgloc.evaluation.predict.predict``) and the fixed
  cost of one ``evaluate`` (model load, files, plots);
- **setup**: a process start (``import hgloc.training.train``) and the model build,

then projects the wall time of Table 1 (both models on the seven scenes, 120 epochs: 14
runs, 6.24M training images) from the real 7-Scenes split sizes, one run after the other
and with ``--jobs``, with ``last.pt`` written every epoch (before) and by the new policy
(every ``--save-every-min`` minutes and at the end), and prints the breakdown.

    python -m benchmarks.table1_budget --device cuda      # on a GPU: the paper's sizes
    python -m benchmarks.table1_budget                    # on CPU: batch 4 (a CPU note says so)
    python -m benchmarks.table1_budget --quick            # seconds: tiny model, a dry run

The projection is arithmetic over the measured rates: epochs take max(compute, loading)
(workers load while the device computes); with ``--jobs N`` on G GPUs the wall time is the
larger of the GPU work divided by G (kernels of processes sharing a GPU take turns) and
the longest of N parallel lanes of whole runs (what sharing hides: loading stalls,
checkpoint writes, evaluation, start-up).
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from benchmarks import write_json_report

#: 7-Scenes frames per split (train, test): Shotton et al. 2013, the dataset's TrainSplit/TestSplit.
SPLITS = {
    "chess": (4000, 2000),
    "fire": (2000, 2000),
    "heads": (1000, 1000),
    "office": (6000, 4000),
    "pumpkin": (4000, 2000),
    "redkitchen": (7000, 5000),
    "stairs": (2000, 1000),
}
MODELS = ("hourglass-pose", "hourglasssum-pose")
EPOCHS, BATCH = 120, 40


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _config(model: str, options: dict, size: int, batch: int, device: str, out="", **kw):
    from hgloc.training.config import TrainConfig

    return TrainConfig(
        data="",
        scene="chess",
        out=str(out),
        model=model,
        model_options=options,
        encoder_weights=None,
        crop_size=(size, size),
        batch_size=batch,
        device=device,
        **kw,
    )


def _stored_side(crop: int) -> int:
    """The stored smaller side for a crop side, in the paper's ratio (256 for 224)."""
    return round(crop * 256 / 224)


def _trainer_run(cfg, device: torch.device, precision: str, compile: bool = False):
    """The trainer's own :class:`hgloc.training.loop.Run` for ``cfg`` (no data, no evaluator)."""
    from hgloc.data.augment import TrainAugment
    from hgloc.training.checkpoints import Checkpoints, Trained
    from hgloc.training.distributed import DistInfo
    from hgloc.training.loop import Preemption, Run, RunData
    from hgloc.training.signals import StopSignals
    from hgloc.training.train import build_training

    model, loss_fn, opt, sched = build_training(cfg, device)
    augment = TrainAugment(tuple(cfg.crop_size), (0.5, 0.5, 0.5), (0.25, 0.25, 0.25)).to(device)
    side = _stored_side(cfg.crop_size[0])
    net = torch.compile(model) if compile else model
    return Run(
        config=cfg,
        d=DistInfo(),
        device=device,
        precision=precision,
        trained=Trained(net=net, model=model, loss_fn=loss_fn, opt=opt, sched=sched),
        data=RunData(train_ds=None, augment=augment, evaluator=None),
        files=Checkpoints(
            out=Path(cfg.out or "."),
            full_config={"model": cfg.model},
            validation="",
            best=math.inf,
            stats={"mean": [0.5] * 3, "std": [0.25] * 3, "image_size": side},
        ),
        preemption=Preemption(StopSignals()),
    )


def step_rate(
    model: str,
    options: dict,
    size: int,
    batch: int,
    *,
    device: torch.device,
    precision: str,
    iters: int,
    warmup: int,
    compile: bool = False,
) -> tuple[dict, object]:
    """Time the trainer's step (:meth:`hgloc.training.loop.Run.step`); return ``(row, run)``."""
    from hgloc.training.precision import precision_context, resolve_precision

    cfg = _config(model, options, size, batch, device.type)
    resolved = resolve_precision(device, precision)
    start = time.perf_counter()
    run = _trainer_run(cfg, device, resolved, compile=compile)
    _sync(device)
    build_s = time.perf_counter() - start
    side = _stored_side(size)
    g = torch.Generator().manual_seed(0)
    images = torch.randint(0, 256, (batch, 3, side, side * 4 // 3), generator=g, dtype=torch.uint8)
    images = images.to(device)
    q = torch.nn.functional.normalize(torch.randn(batch, 4, generator=g), dim=-1).to(device)
    t = torch.randn(batch, 3, generator=g).to(device)
    run.trained.net.train()

    def step():
        run.step(images, q, t)

    with precision_context(device, resolved):
        start = time.perf_counter()
        step()
        _sync(device)
        first_s = time.perf_counter() - start
        for _ in range(max(0, warmup - 1)):
            step()
        _sync(device)
        start = time.perf_counter()
        for _ in range(iters):
            step()
        _sync(device)
        seconds = time.perf_counter() - start
    row = {
        "model": model,
        "compile": compile,
        "precision": resolved,
        "batch": batch,
        "size": size,
        "images_per_s": batch * iters / seconds,
        "build_s": build_s,
        "first_step_s": first_s,
        "parameters": sum(p.numel() for p in run.trained.model.parameters()),
    }
    return row, run


def make_shards(root: Path, frames: int, test_frames: int, side: int) -> tuple[Path, str]:
    """A synthetic 640x480 scene prepared at smaller side ``side``: ``(data, scene)``."""
    from benchmarks.loader import make_scene
    from hgloc.data.prepare.config import PrepareConfig
    from hgloc.data.prepare.pipeline import prepare

    make_scene(root / "src", name="budget", frames=frames, test_frames=test_frames)
    prepare(
        PrepareConfig(
            root=root / "src",
            out=root / "data",
            scenes=["budget"],
            workers=min(4, os.cpu_count() or 1),
            image_size=side,
            progress=False,
        )
    )
    return root / "data", "budget"


def loader_rate(data: Path, scene: str, batch: int, workers: int, device: torch.device) -> float:
    """Images/s of shuffled uint8 training batches (one warm-up pass, then one timed)."""
    from torch.utils.data import DataLoader

    from hgloc.data.shards import ShardDataset

    ds = ShardDataset(data, scene, "train")
    pin = device.type == "cuda"
    loader = DataLoader(
        ds,
        batch_size=batch,
        shuffle=True,
        num_workers=workers,
        persistent_workers=workers > 0,
        pin_memory=pin,
    )
    for _ in loader:
        pass
    n, start = 0, time.perf_counter()
    for b in loader:
        b["image"].to(device, non_blocking=True)
        n += b["image"].shape[0]
    _sync(device)
    return n / (time.perf_counter() - start)


def checkpoint_seconds(run, folder: Path, repeats: int) -> dict:
    """Seconds of the trainer's last.pt and final.pt writes (mean of ``repeats``)."""
    import dataclasses

    from hgloc.training.runfolder import END_OF_SCHEDULE

    run.files.out, run.config = folder, dataclasses.replace(run.config, out=str(folder))
    net, opt, device = run.trained.model, run.trained.opt, run.device
    last, final = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        run.save_last(1)
        last.append(time.perf_counter() - start)
        start = time.perf_counter()
        run.save("final.pt", 1, END_OF_SCHEDULE)
        final.append(time.perf_counter() - start)
    # What a background writer would first need: a host copy of every tensor.
    _sync(device)
    start = time.perf_counter()
    snap = [v.detach().to("cpu", copy=True) for v in net.state_dict().values()]
    snap += [
        v.to("cpu", copy=True)
        for s in opt.state.values()
        for v in s.values()
        if isinstance(v, torch.Tensor)
    ]
    snapshot_s = time.perf_counter() - start
    del snap
    return {
        "last_pt_s": sum(last) / repeats,
        "final_pt_s": sum(final) / repeats,
        "last_pt_gb": (folder / "last.pt").stat().st_size / 1e9,
        "final_pt_gb": (folder / "final.pt").stat().st_size / 1e9,
        "snapshot_s": snapshot_s,
        "repeats": repeats,
    }


def eval_rates(net, data: Path, scene: str, size: int, device: torch.device, folder: Path) -> dict:
    """Evaluation images/s (``predict``) and the fixed seconds of one ``evaluate`` call."""
    from hgloc.data.shards import ShardDataset
    from hgloc.evaluation.evaluate import EvalConfig, evaluate
    from hgloc.evaluation.predict import predict

    ds = ShardDataset(data, scene, "train")
    predict(net, ds, (size, size), ds.mean, ds.std, device)  # warm-up
    _sync(device)
    start = time.perf_counter()
    predict(net, ds, (size, size), ds.mean, ds.std, device)
    _sync(device)
    rate = len(ds) / (time.perf_counter() - start)
    test = ShardDataset(data, scene, "test")
    start = time.perf_counter()
    evaluate(
        EvalConfig(
            checkpoint=folder / "final.pt",
            data=data,
            scene=scene,
            out=folder / "eval",
            device=device.type,
            progress=False,
        )
    )
    wall = time.perf_counter() - start
    return {"images_per_s": rate, "fixed_s": max(0.0, wall - len(test) / rate), "frames": len(ds)}


def startup_seconds() -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import hgloc.training.train"], check=True)
    return time.perf_counter() - start


# -- the projection ------------------------------------------------------------------------


def _writes(epoch_s: float, write_s: float, epochs: int, every_min: float | None) -> int:
    """How many last.pt writes a run makes (None: every epoch), the writes' own time counted."""
    if every_min is None:
        return epochs
    t = last = 0.0
    n = 0
    for e in range(1, epochs + 1):
        t += epoch_s
        if e == epochs or t - last >= every_min * 60:
            n += 1
            t += write_s
            last = t
    return n


def _makespan(durations: list[float], lanes: int) -> float:
    """The longest lane when runs go, longest first, to the lane that frees first."""
    heap = [0.0] * max(1, lanes)
    for d in sorted(durations, reverse=True):
        heapq.heappush(heap, heapq.heappop(heap) + d)
    return max(heap)


def project(
    m: dict,
    *,
    workers: int = 4,
    epochs: int = EPOCHS,
    batch: int = BATCH,
    every_min: float | None = 10.0,
    jobs: int = 1,
    gpus: int = 1,
) -> dict:
    """Return the projected seconds of Table 1 by part, from measured rates ``m``.

    ``m``: ``step`` (model -> training images/s), ``loader_per_worker``, ``last_pt_s``,
    ``final_pt_s``, ``eval`` (images/s), ``eval_fixed_s``, ``setup`` (model -> seconds).
    ``every_min=None``: last.pt every epoch (before the policy).
    """
    parts = {"compute": 0.0, "data": 0.0, "checkpoints": 0.0, "evaluation": 0.0, "setup": 0.0}
    runs, gpu = [], 0.0
    for model in MODELS:
        for n_train, n_test in SPLITS.values():
            images = (n_train // batch) * batch  # the last partial batch is dropped
            compute_e = images / m["step"][model]
            data_e = images / (m["loader_per_worker"] * max(1, workers))
            epoch_s = max(compute_e, data_e)
            n = _writes(epoch_s, m["last_pt_s"], epochs, every_min)
            run = {
                "compute": epochs * compute_e,
                "data": epochs * max(0.0, data_e - compute_e),
                "checkpoints": n * m["last_pt_s"] + m["final_pt_s"],
                "evaluation": m["eval_fixed_s"] + n_test / m["eval"],
                "setup": m["setup"][model],
            }
            for k, v in run.items():
                parts[k] += v
            runs.append(sum(run.values()))
            gpu += run["compute"]
    sequential = sum(runs)
    wall = sequential if jobs <= 1 else max(gpu / max(1, gpus), _makespan(runs, jobs))
    return {
        **parts,
        "total": wall,
        "sequential": sequential,
        "checkpoint_share": parts["checkpoints"] / sequential,
    }


def budget_table(m: dict, workers: int, jobs: int, gpus: int, every_min: float) -> list[dict]:
    rows = []
    for policy, every in (
        ("every epoch (before)", None),
        (f"every {every_min:g} min + end", every_min),
    ):
        for j in (1, jobs) if jobs > 1 else (1,):
            p = project(m, workers=workers, every_min=every, jobs=j, gpus=gpus)
            rows.append({"last.pt": policy, "jobs": j, **p})
    return rows


def _minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f} min" if seconds < 7200 else f"{seconds / 3600:.1f} h"


def print_table(rows: list[dict]) -> None:
    print(
        "| last.pt | jobs | compute | data | checkpoints | evaluation | setup | wall "
        "| checkpoint share |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for r in rows:
        cells = [
            _minutes(r[k])
            for k in ("compute", "data", "checkpoints", "evaluation", "setup", "total")
        ]
        print(
            f"| {r['last.pt']} | {r['jobs']} | "
            + " | ".join(cells)
            + f" | {100 * r['checkpoint_share']:.1f}% |"
        )


def measure(a) -> dict:
    """Measure this machine's rates (the options of :func:`main`); return the report."""
    device = torch.device(a.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("table1_budget: CUDA is not available here (leave out --device for CPU)")
    cuda = device.type == "cuda"
    if a.quick:
        options, size, batch, iters, warmup = (
            {"head": "spp", "hidden": 64, "spp_levels": [1, 2]},
            32,
            8,
            2,
            1,
        )
        frames, test_frames, models = 24, 8, ("hourglasssum-pose",)
    else:
        options, size = {"head": "conv"}, a.size
        batch = a.batch or (BATCH if cuda else 4)
        iters, warmup = a.iters or (20 if cuda else 2), 5 if cuda else 1
        (frames, test_frames), models = ((400, 40) if cuda else (80, 8)), MODELS
    side = _stored_side(size)
    gpu = torch.cuda.get_device_name(device) if cuda else "no GPU"
    where = f"{os.cpu_count()}-core {platform.machine()} CPU, {gpu}, torch {torch.__version__}"
    note = (
        ""
        if cuda and batch == BATCH and size == 224 and not a.quick
        else (
            f"NOTE: measured at batch {batch}, crop {size}"
            + (" with a tiny SPP model (--quick)" if a.quick else "")
            + f" on {device.type}; the paper's runs use batch 40, crop 224 on a GPU."
        )
    )
    report = {"machine": where, "device": str(device), "note": note, "batch": batch, "size": size}
    steps, setup, kept = [], {}, None
    startup = startup_seconds()
    for model in models:
        kept = None  # one paper model in memory at a time
        kw = {"device": device, "precision": a.precision, "iters": iters, "warmup": warmup}
        row, objs = step_rate(model, options, size, batch, **kw)
        steps.append(row)
        setup[model] = startup + row["build_s"]
        print(
            f"step {model}: {row['images_per_s']:.1f} img/s ({row['precision']}, "
            f"batch {batch}, {size}x{size})",
            flush=True,
        )
        if a.compile and model == models[-1]:  # one model: compiling takes a minute or more
            crow, _ = step_rate(model, options, size, batch, compile=True, **kw)
            steps.append(crow)
            print(
                f"step {model} --compile: {crow['images_per_s']:.1f} img/s "
                f"(first step {crow['first_step_s']:.1f} s)",
                flush=True,
            )
        kept = objs
    report["step"] = steps
    report["setup"] = setup
    report["models"] = list(models)
    with tempfile.TemporaryDirectory(dir=a.ckpt_dir, prefix=".table1_budget-") as tmp:
        tmp = Path(tmp)
        weights = kept.trained.model.state_dict().values()
        need = sum(t.numel() * t.element_size() for t in weights) * 3.2
        free = shutil.disk_usage(tmp).free
        if free < 2 * need:
            raise SystemExit(
                f"table1_budget: {free / 1e9:.1f} GB free in {a.ckpt_dir}; "
                f"need {2 * need / 1e9:.1f} GB"
            )
        report["checkpoint"] = checkpoint_seconds(kept, tmp, repeats=1 if a.quick else 2)
        c = report["checkpoint"]
        print(
            f"checkpoint: last.pt {c['last_pt_gb']:.2f} GB in {c['last_pt_s']:.2f} s, final.pt "
            f"{c['final_pt_gb']:.2f} GB in {c['final_pt_s']:.2f} s, "
            f"snapshot {c['snapshot_s']:.2f} s",
            flush=True,
        )
        data, scene = make_shards(tmp / "scene", frames, test_frames, side)
        report["loader"] = {
            f"workers_{w}": loader_rate(data, scene, batch, w, device) for w in (0, 1, 2)
        }
        per_worker = report["loader"]["workers_1"]
        print(
            f"loader: {per_worker:.1f} img/s with 1 worker, "
            f"{report['loader']['workers_2']:.1f} with 2",
            flush=True,
        )
        report["eval"] = eval_rates(kept.trained.model, data, scene, size, device, tmp)
        print(
            f"evaluation: {report['eval']['images_per_s']:.1f} img/s, "
            f"{report['eval']['fixed_s']:.1f} s fixed",
            flush=True,
        )
    return report


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(
        allow_abbrev=False,
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--device", default="cpu", help="cuda (the point of it) or cpu")
    p.add_argument("--batch", type=int, default=None, help="batch (default: 40 on CUDA, 4 on CPU)")
    p.add_argument("--size", type=int, default=224, help="crop side")
    p.add_argument(
        "--precision", default="tf32", help="training precision (recipes/table1.py: tf32)"
    )
    p.add_argument("--iters", type=int, default=None, help="timed steps (default: 20 CUDA, 2 CPU)")
    p.add_argument(
        "--workers", type=int, default=4, help="DataLoader workers of each run (projection)"
    )
    p.add_argument("--jobs", type=int, default=2, help="--jobs of the projection's concurrent rows")
    p.add_argument("--gpus", type=int, default=1, help="GPUs of the projection's concurrent rows")
    p.add_argument("--save-every-min", type=float, default=10.0, help="the policy projected")
    p.add_argument(
        "--compile",
        action="store_true",
        help="also time hourglasssum-pose's step with torch.compile",
    )
    p.add_argument(
        "--ckpt-dir",
        type=Path,
        default=Path("."),
        help="where checkpoints are timed (the runs' disk)",
    )
    p.add_argument(
        "--assume-images-per-s",
        type=float,
        default=None,
        help="project with this training step rate instead of the measured one (an estimate)",
    )
    p.add_argument(
        "--assume-eval-images-per-s",
        type=float,
        default=None,
        help="project with this evaluation rate instead of the measured one (an estimate)",
    )
    p.add_argument(
        "--quick", action="store_true", help="tiny model and sizes: a dry run in seconds"
    )
    p.add_argument("--out", type=Path, default=None, help="also write the JSON report here")
    p.add_argument(
        "--from",
        dest="source",
        type=Path,
        default=None,
        help="measure nothing: project again from a JSON report written by --out (with other "
        "--workers/--jobs/--assume-* settings)",
    )
    a = p.parse_args(argv)
    report = json.loads(a.source.read_text()) if a.source is not None else measure(a)
    where, note, c = report["machine"], report["note"], report["checkpoint"]
    steps, setup, models = report["step"], dict(report["setup"]), report["models"]
    rate = {r["model"]: r["images_per_s"] for r in steps if not r["compile"]}
    for model in MODELS:  # --quick times one model: the other is taken as equal
        rate.setdefault(model, rate[models[0]])
        setup.setdefault(model, setup[models[0]])
    if a.assume_images_per_s:
        rate = dict.fromkeys(MODELS, a.assume_images_per_s)
    m = {
        "step": rate,
        "loader_per_worker": report["loader"]["workers_1"],
        "last_pt_s": c["last_pt_s"],
        "final_pt_s": c["final_pt_s"],
        "eval": a.assume_eval_images_per_s or report["eval"]["images_per_s"],
        "eval_fixed_s": report["eval"]["fixed_s"],
        "setup": setup,
    }
    rows = budget_table(m, a.workers, a.jobs, a.gpus, a.save_every_min)
    report.update(
        rates=m,
        projection=rows,
        assumed_images_per_s=a.assume_images_per_s,
        assumed_eval_images_per_s=a.assume_eval_images_per_s,
    )
    print(f"\n## Table 1 budget ({where})\n")
    if note:
        print(note + "\n")
    for what, value in (
        ("training", a.assume_images_per_s),
        ("evaluation", a.assume_eval_images_per_s),
    ):
        if value:
            print(f"ESTIMATE: {what} at an assumed {value:g} img/s, not measured.\n")
    rates = ", ".join(f"{k} {v:.1f} img/s" for k, v in rate.items())
    print(
        f"14 runs x {EPOCHS} epochs, batch {BATCH}, {a.workers} workers a run; training {rates}\n"
    )
    print_table(rows)
    before, after = rows[0], next(r for r in rows if r["last.pt"] != rows[0]["last.pt"])
    ratio = before["checkpoints"] / after["checkpoints"]
    print(
        f"\ncheckpoints: {100 * before['checkpoint_share']:.1f}% of the time before, "
        f"{100 * after['checkpoint_share']:.1f}% after ({ratio:.0f}x less checkpoint time)"
    )
    if a.out is not None:
        write_json_report(a.out, report)
    return report


if __name__ == "__main__":
    main()
