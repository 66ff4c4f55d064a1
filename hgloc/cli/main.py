"""The ``hgloc`` command: thin argument parsing over the library functions.

Exit status: 0 on success, 1 on a runtime error (bad data, bad checkpoint: the message
names the file and the problem), 2 on a usage error (argparse).
"""

from __future__ import annotations

import argparse
import os
import sys

from hgloc import __version__
from hgloc.cli.demo import DemoConfig, run_demo
from hgloc.core.errors import HglocError
from hgloc.core.options import HelpFormatter, add_options, from_args
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.data.readers.formats import formats, get_format
from hgloc.data.views_preview import ViewsConfig, write_views
from hgloc.deploy.export import ExportConfig, export
from hgloc.deploy.localize import LocalizeConfig, run_localize
from hgloc.deploy.refine import RefineEstimatesConfig, run_refine
from hgloc.evaluation.evaluate import EvalConfig, evaluate_many
from hgloc.evaluation.score import ScoreConfig, run_score
from hgloc.experiments.launch import LaunchOptions, launch_train
from hgloc.inference.refinement import PrepareFeatures, build_feature_caches
from hgloc.models import describe_encoders, describe_presets
from hgloc.models.options import ModelOverrides
from hgloc.refine import FeatureExtractor
from hgloc.reporting.tables import eval_lines, presets_table
from hgloc.synth.synthesize import SynthConfig, run_synth
from hgloc.synth.writer import LAYOUTS
from hgloc.training.config import TrainConfig
from hgloc.training.train import train

_LOCALIZE = (
    "Predict the camera pose of each image file. A file that cannot be localized (a "
    "directory, missing, undecodable, a depth map, smaller than the checkpoint's crop, aspect "
    "ratio beyond 8:1) is reported on stderr as 'hgloc localize: FILE: why' and the others go "
    "on; the exit status is then 1."
)
_EXPORT = (
    "Write DIR/model.pt2 (torch.export), DIR/model.onnx and DIR/model.json. Each takes uint8 "
    "RGB images (B, H, W, 3) at the camera's resolution and returns the camera-to-world pose "
    "q (B, 4; w, x, y, z; w >= 0) and t (B, 3; metres): the resize, centre crop and "
    "normalisation are inside, so neither hgloc nor the manifest is needed to run them. See "
    "docs/outputs.md."
)


_SCORE = (
    "Score pose files (hgloc's, hloc's, DSAC*'s, ...) with the visual-localization benchmark's "
    "rules: per frame the translation error (camera centres) and rotation error, a frame "
    "without an estimate counted as a failure; per method and scene the medians, the recall "
    "at 5 cm / 5 deg, 10 cm / 10 deg and 25 cm / 2 deg, and the recall of the pose error "
    "max(cm, deg) at --threshold. The truth is a pose file or a folder of them, a prepared "
    "dataset or a 7-Scenes or 12-Scenes folder (see --truth). See docs/outputs.md."
)

_REFINE = (
    "Refine the poses of ESTIMATES (visloc lines 'name qw qx qy qz tx ty tz', world-to-camera, "
    "in the data's pose set and camera: hgloc eval's estimates.txt or any method's) against "
    "the training frames of a scene prepared with --depth, and write them in the same format "
    "(every estimate kept: refined where accepted, as given otherwise), for hgloc score. "
    "See docs/refinement.md."
)


def _subcommands() -> list[tuple[str, str, str | None, list]]:
    """``(name, help, description, options)``; options: config classes, or (group, class)."""
    return [
        (
            "prepare",
            "turn a dataset into HDF5 shards: "
            f"{', '.join(f.title for f in formats(strict=False))} (--format)",
            None,
            [
                PrepareConfig,
                ("reference features for --refine (docs/refinement.md)", PrepareFeatures),
            ],
        ),
        (
            "train",
            "train a model on one prepared scene",
            None,
            [
                TrainConfig,
                ("model options (override the preset)", ModelOverrides),
                ("where it runs: Slurm or a child process (docs/cluster.md)", LaunchOptions),
            ],
        ),
        ("eval", "evaluate checkpoints on test splits", None, [EvalConfig]),
        ("localize", "predict the camera pose of image files", _LOCALIZE, [LocalizeConfig]),
        (
            "export",
            "export a checkpoint as a deployable model (torch.export .pt2, ONNX)",
            _EXPORT,
            [ExportConfig],
        ),
        (
            "synth",
            f"render a synthetic scene in a dataset's layout ({', '.join(LAYOUTS)})",
            None,
            [SynthConfig],
        ),
        ("demo", "synth -> prepare -> train -> eval on CPU in a few minutes", None, [DemoConfig]),
        (
            "score",
            "score pose estimates of any method against a ground truth (recalls, "
            "medians, missing frames)",
            _SCORE,
            [ScoreConfig],
        ),
        (
            "refine",
            "refine any method's pose estimates against a scene's training RGB-D "
            "(features, depth-lifted points, PnP-RANSAC)",
            _REFINE,
            [RefineEstimatesConfig],
        ),
        (
            "views",
            "write warped views of a scene prepared with --depth as PNGs with their "
            "poses (what train --novel-views trains on)",
            None,
            [ViewsConfig],
        ),
        ("models", "list model presets and encoders with parameter counts", None, []),
    ]


def _parser() -> argparse.ArgumentParser:

    p = argparse.ArgumentParser(
        prog="hgloc",
        allow_abbrev=False,
        description="Image-based camera localization with hourglass networks (Melekhov et al., ICCVW 2017).",
    )
    p.add_argument("--version", action="version", version=f"hgloc {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, help, description, options in _subcommands():
        s = sub.add_parser(
            name,
            help=help,
            description=description,
            formatter_class=HelpFormatter,
            allow_abbrev=False,  # a new flag must never change what an abbreviation meant
        )
        for cls in options:
            if isinstance(cls, tuple):
                group, cls = cls
                add_options(s.add_argument_group(group), cls)
            else:
                add_options(s, cls)
    return p


def _cmd_prepare(a) -> int:

    config = from_args(PrepareConfig, a)
    refs = from_args(PrepareFeatures, a)
    fmt = get_format(config.format) if config.format else None
    if refs.features and not config.depth and fmt is not None and not fmt.points3d:
        raise ValueError(  # before any work: a usage error
            "--features builds the references from registered depth: "
            f"add --depth (a --format {fmt.name} scene has no 3D points otherwise)"
        )
    if refs.features:
        FeatureExtractor(refs.features, refs.max_keypoints)  # missing DISK weights: now, not after
    manifests = prepare(config)
    for p in manifests:
        print(p)
    if refs.features:
        scenes = [p.parent.name for p in manifests]
        for p in build_feature_caches(
            config.out, scenes, refs.features, refs.max_keypoints, progress=config.progress
        ):
            print(p)
    return 0


def _cmd_train(a) -> int:

    overrides = from_args(ModelOverrides, a).as_options()
    config, where = from_args(TrainConfig, a, model_options=overrides), from_args(LaunchOptions, a)
    if where.launcher != "serial":  # --launcher slurm: submitted, it runs later
        return launch_train(config, where)
    run = train(config)
    print(f"run: {run}")
    return 0


def _cmd_eval(a) -> int:

    config = from_args(EvalConfig, a)

    def show(summary: dict) -> None:
        for line in eval_lines(summary):
            print(line, flush=True)

    evaluate_many(config, on_result=show)
    if config.table is not None:
        print(f"table: {config.table}")
    return 0


def _cmd_localize(a) -> int:

    config = from_args(LocalizeConfig, a)
    n, failed = run_localize(config)
    if config.output is not None:
        print(f"wrote {n} pose(s) to {config.output} ({config.format})")
    return 1 if failed else 0


def _cmd_export(a) -> int:

    for line in export(from_args(ExportConfig, a)):
        print(line, flush=True)
    return 0


def _cmd_synth(a) -> int:

    print(run_synth(from_args(SynthConfig, a)))
    return 0


def _cmd_demo(a) -> int:

    return run_demo(from_args(DemoConfig, a))


def _cmd_score(a) -> int:

    run_score(from_args(ScoreConfig, a))
    return 0


def _cmd_refine(a) -> int:

    run_refine(from_args(RefineEstimatesConfig, a))
    return 0


def _cmd_views(a) -> int:

    for path in write_views(from_args(ViewsConfig, a)):
        print(path)
    return 0


def _cmd_models(a) -> int:

    print(presets_table(describe_presets()).rstrip("\n"))
    print(
        "\nparameters at 224x224 input. The conv head's FC layer (32x56x56 = 100,352 -> 2048) alone\n"
        "has 205.5M parameters (~0.8 GB of fp32 weights; Adam triples that); '--head spp' replaces\n"
        "the conv module with spatial pyramid pooling (~27-30M parameters in all)."
    )
    encoders = [
        {**row, "channels": row["channels"] and ",".join(map(str, row["channels"]))}
        for row in describe_encoders()
    ]
    print("\nencoders (hgloc train --encoder NAME; the presets' is resnet34):")
    print(presets_table(encoders).rstrip("\n"))
    return 0


COMMANDS = {
    "prepare": _cmd_prepare,
    "train": _cmd_train,
    "eval": _cmd_eval,
    "localize": _cmd_localize,
    "export": _cmd_export,
    "synth": _cmd_synth,
    "demo": _cmd_demo,
    "score": _cmd_score,
    "refine": _cmd_refine,
    "views": _cmd_views,
    "models": _cmd_models,
}


def main(argv: list[str] | None = None) -> int:
    """Run the ``hgloc`` command line; return the exit status.

    A library error is one line on stderr and its exit code (an :exc:`HglocError`'s own, 1 for
    a file in the way, 2 for a value the library rejects), not a traceback; Ctrl-C gives 130.

    Args:
        argv: the arguments after ``hgloc`` (None: ``sys.argv[1:]``).
    """
    args = _parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except HglocError as err:
        print(f"hgloc {args.command}: error: {err}", file=sys.stderr)
        return err.exit_code
    except FileExistsError as err:
        print(f"hgloc {args.command}: error: {err}", file=sys.stderr)
        return 1
    except ValueError as err:  # an argument value the library rejected: a usage error
        print(f"hgloc {args.command}: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `hgloc models | head`: the reader left early, not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print(f"hgloc {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
