"""What training on novel views buys: the same model, seed and steps with and without them.

Per scene and seed, two runs of the demo's model (``hgloc.cli.demo.DemoConfig``: SPP head,
hidden 256, 32x32 crops of images stored at smaller side 40, batch 32, beta 1, CPU) for
``--epochs`` epochs (default 30, half the demo's, the lr dropped 10x after three quarters) that
differ only in ``--novel-views`` (0 against ``--fraction``, with ``--view-shift`` and
``--view-rot``); both evaluated on the test split (``final.pt``, nothing chosen on test).
Printed per scene: each seed's median translation and rotation errors, their mean ± std
over the seeds, the ratio of the means (views / none; the target is <= 0.8) and the
training images/s (median over epochs; the ratio is the step-time cost).

Scenes (both synthetic, so that they need no download):

- ``demo``: the demo's room and loops (``hgloc synth``'s sequences 1, 2 train, 3 test, 200
  frames each), whose test loop passes close to the training loops;
- ``chess-paths``: the room rendered along the real chess train and test camera paths
  (``hgloc synth --trajectory``; ``--paths DIR`` holds ``chess_train.txt`` and
  ``chess_test.txt``, e.g. the dslam pGT folder of tsattler/visloc_pseudo_gt_limitations),
  every ``--every``-th frame: the real coverage gap between separate recordings.

    python -m benchmarks.novel_views_accuracy --paths PGT/dslam/7scenes [--seeds 3]
        [--scenes demo,chess-paths] [--work cache/bench/novel_views] [--json OUT.json]

Runs that already finished (their ``summary.json`` exists) are reused, so an interrupted
benchmark continues where it stopped.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from benchmarks import print_rows, write_json_report
from hgloc.cli.demo import DemoConfig
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.evaluation.evaluate import EvalConfig, evaluate
from hgloc.synth import synth_scene
from hgloc.training.train import train

SCENES = ("demo", "chess-paths")


def _raw_scene(name: str, raw: Path, paths: Path | None, every: int, demo: DemoConfig) -> None:
    if (raw / name / "TestSplit.txt").exists():
        return
    if name == "demo":
        synth_scene(
            raw, scene=name, frames=demo.frames, image_size=demo.render_size, progress="off"
        )
        return
    if paths is None:
        raise SystemExit("--scenes chess-paths needs --paths DIR (chess_train.txt, chess_test.txt)")
    synth_scene(
        raw,
        scene=name,
        trajectory=paths / "chess_train.txt",
        test_trajectory=paths / "chess_test.txt",
        every=every,
        image_size=demo.render_size,
        progress="off",
    )


def _run(data: Path, scene: str, out: Path, seed: int, views: float, args, demo) -> dict:
    """Train and evaluate one run (or reuse a finished one); return its numbers."""
    summary_file = out / "eval" / "summary.json"
    if not summary_file.exists():
        train(
            demo.train_config(
                data,
                out / "run",
                scene=scene,
                epochs=args.epochs,
                milestones=(round(args.epochs * 0.75),),
                novel_views=views,
                view_shift=args.view_shift,
                view_rot=args.view_rot,
                device="cpu",
                eval_every=0,
                seed=seed,
                progress="off",
            )
        )
        evaluate(
            EvalConfig(
                checkpoint=out / "run" / "final.pt",
                data=data,
                scene=scene,
                out=out / "eval",
                device="cpu",
                progress="off",
            )
        )
    summary = json.loads(summary_file.read_text())
    epochs = [json.loads(line) for line in (out / "run" / "metrics.jsonl").read_text().splitlines()]
    speed = statistics.median(r["images_per_s"] for r in epochs if "images_per_s" in r)
    return {
        "t": summary["median_translation_m"],
        "r": summary["median_rotation_deg"],
        "img_s": speed,
    }


def _spread(values: list[float]) -> tuple[float, float]:
    return statistics.mean(values), (statistics.stdev(values) if len(values) > 1 else 0.0)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    p.add_argument("--scenes", default=",".join(SCENES), help="comma-separated: demo, chess-paths")
    p.add_argument("--paths", type=Path, help="folder of chess_train.txt and chess_test.txt")
    p.add_argument("--every", type=int, default=10, help="chess-paths: every N-th recorded frame")
    p.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 per setting")
    p.add_argument("--epochs", type=int, default=30, help="epochs of every run")
    p.add_argument("--fraction", type=float, default=0.5, help="--novel-views of the view runs")
    p.add_argument("--view-shift", type=float, default=0.1, help="--view-shift (metres)")
    p.add_argument("--view-rot", type=float, default=5.0, help="--view-rot (degrees)")
    p.add_argument("--work", type=Path, default=Path("cache/bench/novel_views"), help="work folder")
    p.add_argument("--json", type=Path, help="write the numbers to this JSON file")
    args = p.parse_args(argv)
    demo = DemoConfig()
    raw, data = args.work / "raw", args.work / "data"
    report = {"settings": {k: str(v) for k, v in vars(args).items()}, "scenes": {}}
    for scene in args.scenes.split(","):
        if scene not in SCENES:
            raise SystemExit(f"unknown scene {scene!r}: expected {', '.join(SCENES)}")
        _raw_scene(scene, raw, args.paths, args.every, demo)
        if not (data / scene / "manifest.json").exists():
            prepare(
                PrepareConfig(
                    root=raw,
                    out=data,
                    scenes=[scene],
                    image_size=demo.image_size,
                    depth=True,
                    depth_camera="synth",
                    progress="off",
                )
            )
        tag = f"views{args.fraction:g}-s{args.view_shift:g}-r{args.view_rot:g}-e{args.epochs}"
        runs = {"none": [], "views": []}
        for seed in range(args.seeds):
            for name, views in (("none", 0.0), ("views", args.fraction)):
                folder = (
                    args.work / "runs" / scene / ("none" if views == 0 else tag) / f"seed{seed}"
                )
                runs[name].append(_run(data, scene, folder, seed, views, args, demo))
                r = runs[name][-1]
                print(
                    f"{scene} seed {seed} {name:5s}: {r['t']:.3f} m {r['r']:.2f} deg "
                    f"{r['img_s']:.0f} img/s",
                    flush=True,
                )
        rows = []
        for name in ("none", "views"):
            (t, st), (r, sr) = (_spread([x[k] for x in runs[name]]) for k in ("t", "r"))
            speed = statistics.median(x["img_s"] for x in runs[name])
            rows.append(
                {
                    "case": f"{scene}, {name if name == 'none' else tag}",
                    "t": t,
                    "t_std": st,
                    "r": r,
                    "r_std": sr,
                    "img_s": speed,
                }
            )
        for key in ("t", "r", "img_s"):
            rows[1][f"{key}_ratio"] = rows[1][key] / rows[0][key]
        report["scenes"][scene] = {"runs": runs, "rows": rows}
        print_rows(
            rows,
            [
                ("case", "case", "32s"),
                ("t mean m", "t", "8.3f"),
                ("± std", "t_std", "6.3f"),
                ("r mean deg", "r", "10.2f"),
                ("± std", "r_std", "6.2f"),
                ("img/s", "img_s", "6.0f"),
            ],
        )
        v = rows[1]
        print(
            f"{scene}: views/none translation {v['t_ratio']:.2f}x, rotation {v['r_ratio']:.2f}x, "
            f"images/s {v['img_s_ratio']:.2f}x (step time {1 / v['img_s_ratio']:.2f}x) over "
            f"{args.seeds} seed(s)"
        )
    if args.json:
        write_json_report(args.json, report)
    return report


if __name__ == "__main__":
    main()
