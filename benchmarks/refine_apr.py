"""What refinement does to an APR's poses: the network's estimates before and after, scored alike.

The scene is the synthetic room rendered along chess's real train and test camera paths
(``hgloc synth --trajectory``, every ``--every``-th recorded frame; ``--paths DIR`` holds
``chess_train.txt`` and ``chess_test.txt``, e.g. the dslam pGT folder of
tsattler/visloc_pseudo_gt_limitations), or with ``--scene demo`` the demo's loops. The APR is
the one ``benchmarks/novel_views_accuracy.py`` trains (the demo's model: SPP head, 32x32 crops
of images stored at smaller side 40, ``--epochs``, no novel views). Its ``estimates.txt`` is
refined by ``hgloc refine`` against the same render prepared a second time at the shards'
usual size (``--refine-size``, default 256) with registered depth: refinement needs images a
feature detector can use, the APR does not. Both files are scored by ``hgloc score`` against
the test split (the truth of the prepared data). Printed: the two rows, the ratio of the
medians (refined / network; the target is <= 0.2), the accepted share and the seconds per
query.

    python -m benchmarks.refine_apr --paths PGT/dslam/7scenes [--epochs 30] [--work DIR]

Finished steps (a render, a prepared folder, a run, an evaluation) are reused.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from benchmarks import write_json_report
from hgloc.cli.demo import DemoConfig
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.deploy.refine import RefineEstimatesConfig, run_refine
from hgloc.evaluation.evaluate import EvalConfig, evaluate
from hgloc.evaluation.score import ScoreConfig, score
from hgloc.synth import synth_scene
from hgloc.training.train import train


def _render(args, raw: Path, demo: DemoConfig) -> None:
    if (raw / args.scene / "TestSplit.txt").exists():
        return
    if args.scene == "demo":
        synth_scene(
            raw, scene="demo", frames=demo.frames, image_size=demo.render_size, progress="off"
        )
        return
    if args.paths is None:
        raise SystemExit("--scene chess-paths needs --paths DIR (chess_train.txt, chess_test.txt)")
    synth_scene(
        raw,
        scene=args.scene,
        trajectory=args.paths / "chess_train.txt",
        test_trajectory=args.paths / "chess_test.txt",
        every=args.every,
        image_size=demo.render_size,
        progress="off",
    )


def _prepared(raw: Path, out: Path, scene: str, size: int, depth: bool) -> Path:
    if not (out / scene / "manifest.json").exists():
        camera = {"depth_camera": "synth"} if depth else {}
        prepare(
            PrepareConfig(
                root=raw,
                out=out,
                scenes=[scene],
                image_size=size,
                depth=depth,
                progress="off",
                **camera,
            )
        )
    return out


def _network(args, data: Path, demo: DemoConfig) -> Path:
    """Train the APR and evaluate it (or reuse them); return its estimates.txt."""
    run, ev = args.work / "run", args.work / "eval"
    if not (run / "final.pt").exists():
        train(
            demo.train_config(
                data,
                run,
                scene=args.scene,
                epochs=args.epochs,
                milestones=(round(args.epochs * 0.75),),
                device="cpu",
                eval_every=0,
                seed=0,
                progress="off",
            )
        )
    if not (ev / "estimates.txt").exists():
        evaluate(
            EvalConfig(
                checkpoint=run / "final.pt",
                data=data,
                scene=args.scene,
                out=ev,
                device="cpu",
                progress="off",
            )
        )
    return ev / "estimates.txt"


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="chess-paths", choices=("chess-paths", "demo"))
    p.add_argument("--paths", type=Path, help="folder of chess_train.txt and chess_test.txt")
    p.add_argument("--every", type=int, default=10, help="chess-paths: every N-th recorded frame")
    p.add_argument("--epochs", type=int, default=30, help="epochs of the APR")
    p.add_argument(
        "--refine-size", type=int, default=256, help="stored smaller side for refinement"
    )
    p.add_argument("--work", type=Path, default=Path("cache/bench/refine_apr"), help="work folder")
    p.add_argument("--json", type=Path, help="write the numbers to this JSON file")
    args = p.parse_args(argv)
    demo = DemoConfig()
    raw = args.work / "raw"
    _render(args, raw, demo)
    small = _prepared(raw, args.work / "data40", args.scene, demo.image_size, depth=False)
    big = _prepared(
        raw, args.work / f"data{args.refine_size}", args.scene, args.refine_size, depth=True
    )
    network = _network(args, small, demo)
    named = args.work / f"{args.scene}_network.txt"
    named.write_text(network.read_text())
    refined = args.work / f"{args.scene}_refined.txt"
    start = time.perf_counter()
    refine = run_refine(
        RefineEstimatesConfig(
            estimates=named,
            data=big,
            scene=args.scene,
            images=raw / args.scene,
            output=refined,
            progress="off",
        )
    )
    seconds = time.perf_counter() - start
    rows = score(ScoreConfig(estimates=(str(named), str(refined)), truth=str(big / args.scene)))
    by = {r["method"]: r for r in rows if r.get("scene") == args.scene}
    net, ref = by["network"], by["refined"]
    report = {
        "settings": {k: str(v) for k, v in vars(args).items()},
        "rows": rows,
        "refinement": refine,
        "seconds": seconds,
    }
    for r in (net, ref):
        print(
            f"{r['method']:8s} median {r['median_translation_cm']:.1f} cm "
            f"{r['median_rotation_deg']:.2f} deg, 5 cm/5 deg {r['recall']['5cm_5deg']:.1%}"
        )
    t_ratio = ref["median_translation_cm"] / net["median_translation_cm"]
    r_ratio = ref["median_rotation_deg"] / net["median_rotation_deg"]
    print(
        f"refined / network: translation {t_ratio:.3f}x, rotation {r_ratio:.3f}x; accepted "
        f"{refine['accepted_fraction']:.1%}, {refine['seconds_per_query']:.2f} s/query"
    )
    if args.json:
        write_json_report(args.json, report)
    print(json.dumps(refine["reasons"]))
    return report


if __name__ == "__main__":
    main()
