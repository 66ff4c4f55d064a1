"""Per-task overhead of the Slurm launcher: a run through submitit vs the same run directly.

One tiny run (the recipes' ``--smoke`` training of HourglassSum-Pose, then its evaluation)
is done three ways, each in a fresh run folder, the ways taking turns:

- **direct**: ``train()`` and ``evaluate()`` in this process (the ``serial`` launcher);
- **child**: the same as a ``python -m hgloc train`` child plus the evaluation here (the
  ``local`` launcher, ``--jobs``);
- **submitit**: the task the ``slurm`` launcher submits (:class:`~hgloc.experiments.slurm_task.RunTask`)
  through submitit's ``LocalExecutor``: pickling, the task's process start, the training
  child, the evaluation in the task, the pickled result read back; what a Slurm array task
  adds to a run, less the queue.

It prints the seconds of each (the fastest of ``--repeats``), the overhead per task
(submitit - direct, and submitit - child: a cluster task starts a process either way) and
the ratios; the target is <= 10 s or <= 1.2x. On the paper's runs (an hour or more each)
the same seconds are noise.

    python -m benchmarks.launcher              # 3 epochs, 2 repeats, on CPU
    python -m benchmarks.launcher --epochs 10 --repeats 3 --json out.json
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch

from benchmarks import write_json_report
from hgloc.experiments.jobs import train_jobs
from hgloc.experiments.recipe import RecipeConfig, recipe_run, resolve_data
from hgloc.experiments.runs import evaluate_one, train_one
from hgloc.experiments.slurm_task import RunTask
from hgloc.experiments.variants import Variant


def _scene(root: Path):
    """Render and prepare the ``--smoke`` scene; return the recipe config and data folder."""
    config = RecipeConfig(out=root, smoke=True, device="cpu", progress="off")
    data, _ = resolve_data(config)
    return config, data


def _run(config, data, folder: Path, epochs: int):
    shutil.rmtree(folder, ignore_errors=True)
    config = dataclasses.replace(config, epochs=epochs)
    return recipe_run(config, data, "smokeroom", Variant("hourglasssum-pose"), folder)


def _direct(run) -> dict:
    train_one(run)
    return evaluate_one(run)


def _child(run) -> dict:
    train_jobs([run], 1)
    return evaluate_one(run)


def _submitit(run, folder: Path) -> dict:
    import submitit

    executor = submitit.LocalExecutor(folder=folder)
    executor.update_parameters(timeout_min=30)
    job = executor.submit(RunTask(run))
    while not job.paths.result_pickle.exists():  # job.result() polls every second
        time.sleep(0.05)
    return job.result()


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    p.add_argument("--epochs", type=int, default=3, help="epochs of the tiny run")
    p.add_argument("--repeats", type=int, default=2, help="runs of each way (the fastest counts)")
    p.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    a = p.parse_args(argv)
    root = Path(tempfile.mkdtemp(prefix="hgloc-launcher-"))
    try:
        config, data = _scene(root)
        ways = {
            "direct": _direct,
            "child": _child,
            "submitit": lambda run: _submitit(run, root / "slurm"),
        }
        best = dict.fromkeys(ways, float("inf"))
        for k in range(a.repeats):
            for name, way in ways.items():
                run = _run(config, data, root / "runs" / name / str(k), a.epochs)
                t0 = time.perf_counter()
                summary = way(run)
                best[name] = min(best[name], time.perf_counter() - t0)
                assert summary["checkpoint_epoch"] == a.epochs, summary
    finally:
        shutil.rmtree(root, ignore_errors=True)
    over, over_child = best["submitit"] - best["direct"], best["submitit"] - best["child"]
    report = {
        "epochs": a.epochs,
        "repeats": a.repeats,
        "threads": torch.get_num_threads(),
        "seconds": best,
        "overhead_s": over,
        "ratio": best["submitit"] / best["direct"],
        "overhead_vs_child_s": over_child,
        "ratio_vs_child": best["submitit"] / best["child"],
        "python": sys.version.split()[0],
    }
    print(
        f"tiny run ({a.epochs} epochs + evaluation, CPU, {report['threads']} threads), "
        f"fastest of {a.repeats}:"
    )
    for name, seconds in best.items():
        print(f"  {name:9s} {seconds:6.2f} s  {seconds / best['direct']:.2f}x direct")
    for what, s, r in (
        ("this process", over, report["ratio"]),
        ("a fresh hgloc train process", over_child, report["ratio_vs_child"]),
    ):
        met = "met" if s <= 10 or r <= 1.2 else "NOT met"
        print(
            f"submitit per-task overhead vs {what}: {s:+.2f} s ({r:.2f}x); target <= 10 s "
            f"or <= 1.2x: {met}"
        )
    if a.json:
        write_json_report(a.json, report)
    return report


if __name__ == "__main__":
    main()
