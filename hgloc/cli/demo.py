"""``hgloc demo``: the whole pipeline on a synthetic scene, on CPU, in a few minutes.

synth (7-Scenes layout) -> prepare (HDF5 shards) -> train -> eval, then the result beside the
mean-pose baseline. The demo shrinks the paper's setup to fit a laptop CPU: images stored
with smaller side 40 instead of 256, 32x32 crops instead of 224, the SPP head with a
256-wide regressor and dropout 0.2, random encoder initialisation (no ImageNet weights are
downloaded) and a 60-epoch schedule with one lr drop. Real 7-Scenes needs the full preset and
pretrained weights (see docs/reproducing.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from hgloc.core.devices import DEVICES
from hgloc.core.options import option
from hgloc.core.progress import progress_option
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.evaluation.baseline import mean_pose_baseline
from hgloc.evaluation.evaluate import EvalConfig, evaluate
from hgloc.evaluation.outputs import check_outputs
from hgloc.reporting.tables import demo_table
from hgloc.synth import synth_scene
from hgloc.training.config import TrainConfig
from hgloc.training.train import train

__all__ = ["DemoConfig", "run_demo"]


@dataclass(frozen=True)
class DemoConfig:
    """Where and on what the demo runs (``hgloc demo``'s options), and its sizes.

    The sizes' defaults finish in a few minutes on 2 CPU cores; only ``out``, ``device`` and
    ``progress`` are command-line options.
    """

    out: str = option("cache/demo", help="working folder")
    device: str = option("cpu", choices=DEVICES, help="device")
    progress: str = progress_option()
    scene: str = option("synthroom", cli=False, help="scene name")
    frames: int = option(200, cli=False, help="frames per sequence")
    render_size: tuple[int, int] = option((480, 640), cli=False, help="rendered image size")
    image_size: int = option(40, cli=False, help="stored smaller side")
    crop: int = option(32, cli=False, help="crop side")
    epochs: int = option(60, cli=False, help="epochs")
    milestones: tuple[int, ...] = option((45,), cli=False, help="lr milestones")
    batch_size: int = option(32, cli=False, help="batch size")
    lr: float = option(1e-3, cli=False, help="learning rate")
    dropout: float = option(0.2, cli=False, help="regressor dropout")
    hidden: int = option(256, cli=False, help="regressor width")
    beta: float = option(1.0, cli=False, help="loss beta")
    seed: int = option(0, cli=False, help="random seed")

    def train_config(self, data, out, **overrides) -> TrainConfig:
        """Return the demo's training: its model, crops and schedule, on CPU, in memory.

        The benchmarks that measure on the demo's model (``benchmarks/novel_views_accuracy.py``,
        ``benchmarks/refine_apr.py``) train with it too.

        Args:
            data: the prepared data folder.
            out: the run folder (replaced: ``overwrite``).
            **overrides: :class:`~hgloc.training.config.TrainConfig` fields that differ
                (``epochs``, ``milestones``, ``novel_views``, ``eval_every``, ``seed``, ...).
        """
        settings = dict(
            data=str(data),
            scene=self.scene,
            out=str(out),
            model="hourglasssum-pose",
            model_options={
                "head": "spp",
                "hidden": self.hidden,
                "spp_levels": [1, 2, 4],
                "dropout": self.dropout,
            },
            encoder_weights=None,
            crop_size=(self.crop, self.crop),
            epochs=self.epochs,
            milestones=self.milestones,
            batch_size=self.batch_size,
            lr=self.lr,
            beta=self.beta,
            device=self.device,
            workers=0,
            in_memory=True,
            overwrite=True,
            seed=self.seed,
            progress=self.progress,
        )
        return TrainConfig(**{**settings, **overrides})


def _step(msg: str, t0: float) -> None:
    print(f"[{time.perf_counter() - t0:6.1f}s] {msg}", flush=True)


def run_demo(config: DemoConfig = DemoConfig()) -> int:
    """Run the demo in ``config.out``; return 0 when the model beats half the mean-pose errors.

    Both median errors (translation and rotation) must be at most half the mean-pose
    baseline's; else the return is 1. A rendering already in ``OUT/raw`` is reused.

    Args:
        config: the working folder, device, progress and the demo's sizes.

    Raises:
        HglocError: ``OUT/eval`` holds files hgloc did not write (checked before any work).
    """
    c, out, device, progress = config, Path(config.out), config.device, config.progress
    t0 = time.perf_counter()
    raw, data, run, ev = out / "raw", out / "data", out / "run", out / "eval"
    check_outputs(ev)  # before minutes of training: an eval folder hgloc cannot replace fails now
    if not (raw / c.scene / "TestSplit.txt").exists():
        _step(
            f"rendering {3 * c.frames} synthetic frames in the 7-Scenes layout -> {raw / c.scene}",
            t0,
        )
        synth_scene(
            raw,
            scene=c.scene,
            train_seqs=(1, 2),
            test_seqs=(3,),
            frames=c.frames,
            seed=c.seed,
            image_size=c.render_size,
            progress=progress,
        )
    _step(f"preparing HDF5 shards (smaller side {c.image_size}) -> {data / c.scene}", t0)
    prepare(
        PrepareConfig(
            root=raw, out=data, scenes=[c.scene], image_size=c.image_size, progress=progress
        )
    )
    _step(
        f"training hourglasssum-pose (SPP head, {c.crop}x{c.crop} crops, {c.epochs} epochs) on {device}; "
        "encoder weights: random init (the demo downloads nothing; real data needs ImageNet weights)",
        t0,
    )
    train(c.train_config(data, run, device=device, eval_every=10, monitor_test=True))
    _step(
        "evaluating final.pt (the end of the schedule; nothing chosen on test) on the test sequence",
        t0,
    )
    summary = evaluate(
        EvalConfig(
            checkpoint=run / "final.pt",
            data=data,
            scene=c.scene,
            out=ev,
            device=device,
            progress=progress,
        )
    )
    base = mean_pose_baseline(data, c.scene)
    ratio_t = summary["median_translation_m"] / base["median_translation_m"]
    ratio_r = summary["median_rotation_deg"] / base["median_rotation_deg"]
    print()
    print(demo_table(c.scene, summary, base))
    print(f"summary:    {ev / 'summary.json'} (per frame: errors.csv, predictions.txt)")
    print(f"trajectory: {ev / 'trajectory.png'} (true paths, predicted centres coloured by error)")
    print(f"curves:     {ev / 'cdf.png'}, {ev / 'errors_over_time.png'}")
    print(
        f"uncertainty: hgloc eval --checkpoint {run / 'final.pt'} --data {data} --samples 20 --out DIR"
    )
    _step("done", t0)
    if ratio_t <= 0.5 and ratio_r <= 0.5:
        print("the model learned: both median errors are at most half the mean-pose baseline's")
        return 0
    print("the model did NOT reach half the mean-pose errors; see metrics.jsonl in", run)
    return 1
