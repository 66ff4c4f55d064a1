"""The ``hgloc`` command: thin argument parsing over the library functions.

Exit status: 0 on success, 1 on a runtime error (bad data, bad checkpoint: the message
names the file and the problem), 2 on a usage error (argparse).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hgloc.errors import HglocError
from hgloc.precision import PRECISIONS


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None


def _size(text: str) -> tuple[int, int]:
    vals = _ints(text.replace("x", ","))
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2 or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"expected a size N or HxW, got {text!r}")
    return vals


def _names(text: str) -> list[str]:
    return [v.strip() for v in text.split(",") if v.strip()]


def _parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = argparse.ArgumentParser(
        prog="hgloc",
        description="Image-based camera localization with hourglass networks (Melekhov et al., ICCVW 2017).",
    )
    from hgloc import __version__

    p.add_argument("--version", action="version", version=f"hgloc {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    from hgloc.cliargs import add_options as _add_options
    from hgloc.data.options import PrepareConfig

    s = sub.add_parser(
        "prepare",
        help="turn 7-Scenes, Cambridge Landmarks, a COLMAP model or a pose list into HDF5 shards",
        formatter_class=fmt,
    )
    _add_options(s, PrepareConfig)

    s = sub.add_parser("train", help="train a model on one prepared scene", formatter_class=fmt)
    s.add_argument("--data", required=True, type=Path, help="folder written by 'hgloc prepare'")
    s.add_argument("--scene", required=True, help="scene name inside --data")
    s.add_argument("--model", default="hourglasssum-pose", help="model preset (see 'hgloc models')")
    s.add_argument(
        "--out",
        required=True,
        type=Path,
        help="run folder for config.json, metrics.jsonl, last.pt, final.pt (and best.pt with --val)",
    )
    s.add_argument("--epochs", type=int, default=120, help="epochs (the paper: 50 + 40 + 30)")
    s.add_argument(
        "--milestones",
        type=_ints,
        default=None,
        help="epochs at which lr drops 10x (default: 50/120 and 90/120 of --epochs)",
    )
    s.add_argument(
        "--batch-size",
        type=int,
        default=40,
        help="global batch size, split across torchrun processes",
    )
    s.add_argument(
        "--lr", type=float, default=1e-3, help="initial learning rate (Adam, betas 0.9/0.99)"
    )
    s.add_argument("--weight-decay", type=float, default=1e-5, help="Adam weight decay")
    s.add_argument(
        "--beta",
        type=float,
        default=None,
        help="orientation weight of the loss (default: per scene, see docs/training.md)",
    )
    s.add_argument(
        "--loss",
        choices=["beta", "learned"],
        default="beta",
        help="fixed-beta loss or learned homoscedastic weighting",
    )
    s.add_argument(
        "--encoder-weights",
        default="imagenet",
        help="imagenet (torchvision cache), none (random init), or a state-dict FILE",
    )
    s.add_argument(
        "--crop-size", type=_size, default=(224, 224), help="training/eval crop, N or HxW"
    )
    s.add_argument(
        "--jitter",
        type=float,
        default=None,
        help="colour-jitter strength (default: off, as in the paper)",
    )
    s.add_argument(
        "--fusion",
        choices=["none", "concat", "sum"],
        default=None,
        help="override the preset's skip fusion",
    )
    s.add_argument(
        "--head", choices=["conv", "spp"], default=None, help="override the preset's head"
    )
    s.add_argument("--spp-levels", type=_ints, default=None, help="SPP pyramid levels, e.g. 1,2,4")
    s.add_argument(
        "--hidden",
        type=int,
        default=None,
        help="width of the regressor's FC layer (the paper: 2048)",
    )
    s.add_argument("--dropout", type=float, default=None, help="regressor dropout (the paper: 0.5)")
    s.add_argument(
        "--val",
        default="none",
        help="validation frames held out of the training split, for best.pt: none, auto (one "
        "whole sequence if the scene has 3+, else the last 15%% of each), or seq-N[,seq-M]",
    )
    s.add_argument(
        "--monitor-test",
        action="store_true",
        help="also record test-split errors every --eval-every epochs (curves only: never "
        "used to choose anything)",
    )
    s.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    s.add_argument(
        "--overwrite", action="store_true", help="replace the run already in OUT (deletes its files)"
    )
    s.add_argument(
        "--device", choices=["auto", "cpu", "cuda"], default="auto", help="training device"
    )
    s.add_argument(
        "--precision",
        choices=list(PRECISIONS),
        default="auto",
        help="auto = bf16 autocast on GPUs with native bf16, else fp32; tf32 = fp32 storage "
        "with TF32 tensor-core math (CUDA); the pose outputs and the loss are fp32 always",
    )
    s.add_argument("--workers", type=int, default=4, help="DataLoader worker processes")
    s.add_argument("--in-memory", action="store_true", help="load the shards into RAM")
    s.add_argument(
        "--eval-every",
        type=int,
        default=10,
        help="evaluate the --val frames (and with --monitor-test the test split) every N "
        "epochs and at the end; 0 = only at the end",
    )
    s.add_argument("--seed", type=int, default=0, help="random seed")
    s.add_argument("--no-progress", action="store_true", help="hide progress bars")

    from hgloc import cliargs as _cliargs
    from hgloc.evaluate import EvalConfig
    from hgloc.export import ExportConfig
    from hgloc.localize import LocalizeConfig

    s = sub.add_parser("eval", help="evaluate checkpoints on test splits", formatter_class=fmt)
    _cliargs.add_options(s, EvalConfig)

    s = sub.add_parser(
        "localize",
        help="predict the camera pose of image files",
        description="Predict the camera pose of each image file. A file that cannot be "
        "localized (a directory, missing, undecodable, a depth map, smaller than the "
        "checkpoint's crop, aspect ratio beyond 8:1) is reported on stderr as "
        "'hgloc localize: FILE: why' and the others go on; the exit status is then 1.",
        formatter_class=fmt,
    )
    _cliargs.add_options(s, LocalizeConfig)

    s = sub.add_parser(
        "export",
        help="export a checkpoint as a deployable model (torch.export .pt2, ONNX)",
        description="Write DIR/model.pt2 (torch.export), DIR/model.onnx and DIR/model.json. "
        "Each takes uint8 RGB images (B, H, W, 3) at the camera's resolution and returns the "
        "camera-to-world pose q (B, 4; w, x, y, z; w >= 0) and t (B, 3; metres): the resize, "
        "centre crop and normalisation are inside, so neither hgloc nor the manifest is "
        "needed to run them. See docs/outputs.md.",
        formatter_class=fmt,
    )
    _cliargs.add_options(s, ExportConfig)

    from hgloc.synth.synthesize import SynthConfig

    s = sub.add_parser(
        "synth",
        help="render a synthetic scene in a dataset's layout (7-Scenes, Cambridge, COLMAP, poses)",
        formatter_class=fmt,
    )
    _add_options(s, SynthConfig)

    s = sub.add_parser(
        "demo",
        help="synth -> prepare -> train -> eval on CPU in a few minutes",
        formatter_class=fmt,
    )
    s.add_argument("--out", type=Path, default=Path("cache/demo"), help="working folder")
    s.add_argument("--device", choices=["auto", "cpu", "cuda"], default="cpu", help="device")

    sub.add_parser("models", help="list model presets with parameter counts", formatter_class=fmt)
    return p


def _cmd_prepare(a) -> int:
    from hgloc.cliargs import from_args as _from_args
    from hgloc.data.options import PrepareConfig
    from hgloc.data.prepare import run_prepare

    for p in run_prepare(_from_args(PrepareConfig, a)):
        print(p)
    return 0


def _cmd_train(a) -> int:
    from hgloc.train import TrainConfig, train

    overrides = {
        "fusion": a.fusion,
        "head": a.head,
        "spp_levels": a.spp_levels,
        "hidden": a.hidden,
        "dropout": a.dropout,
    }
    weights = None if a.encoder_weights.lower() == "none" else a.encoder_weights
    config = TrainConfig(
        data=str(a.data), scene=a.scene, out=str(a.out), model=a.model,
        model_options={k: v for k, v in overrides.items() if v is not None},
        epochs=a.epochs, milestones=a.milestones, lr=a.lr, weight_decay=a.weight_decay,
        batch_size=a.batch_size, beta=a.beta, loss=a.loss, encoder_weights=weights,
        crop_size=a.crop_size, jitter=a.jitter, device=a.device, precision=a.precision,
        workers=a.workers, in_memory=a.in_memory, seed=a.seed, val=a.val,
        monitor_test=a.monitor_test, eval_every=a.eval_every, resume=a.resume,
        overwrite=a.overwrite, progress=not a.no_progress,
    )  # fmt: skip
    run = train(config)
    print(f"run: {run}")
    return 0


def _cmd_eval(a) -> int:
    from hgloc.cliargs import from_args
    from hgloc.evaluate import EvalConfig, evaluate_many
    from hgloc.reporting import eval_lines

    config = from_args(EvalConfig, a)

    def show(summary: dict) -> None:
        for line in eval_lines(summary):
            print(line, flush=True)

    evaluate_many(config, on_result=show)
    if config.table is not None:
        print(f"table: {config.table}")
    return 0


def _cmd_localize(a) -> int:
    from hgloc.cliargs import from_args
    from hgloc.localize import LocalizeConfig, run_localize

    config = from_args(LocalizeConfig, a)
    n, failed = run_localize(config)
    if config.output is not None:
        print(f"wrote {n} pose(s) to {config.output} ({config.format})")
    return 1 if failed else 0


def _cmd_export(a) -> int:
    from hgloc.cliargs import from_args
    from hgloc.export import ExportConfig, export

    for line in export(from_args(ExportConfig, a)):
        print(line, flush=True)
    return 0


def _cmd_synth(a) -> int:
    from hgloc.cliargs import from_args as _from_args
    from hgloc.synth.synthesize import SynthConfig, run_synth

    print(run_synth(_from_args(SynthConfig, a)))
    return 0


def _cmd_demo(a) -> int:
    from hgloc.demo import run_demo

    return run_demo(a.out, device=a.device)


def _cmd_models(a) -> int:
    from hgloc.models import describe_presets

    def cell(v) -> str:
        return "-" if v is None else f"{v:,}" if isinstance(v, int) else str(v)

    rows = describe_presets()
    keys = list(rows[0].keys())
    width = {k: max(len(k), *(len(cell(r[k])) for r in rows)) for k in keys}
    print("  ".join(k.ljust(width[k]) for k in keys).rstrip())
    for r in rows:
        print("  ".join(cell(r[k]).ljust(width[k]) for k in keys).rstrip())
    print(
        "\nparameters at 224x224 input. The conv head's FC layer (32x56x56 = 100,352 -> 2048) alone\n"
        "has 205.5M parameters (~0.8 GB of fp32 weights; Adam triples that); '--head spp' replaces\n"
        "the conv module with spatial pyramid pooling (~27-30M parameters in all)."
    )
    return 0


COMMANDS = {
    "prepare": _cmd_prepare,
    "train": _cmd_train,
    "eval": _cmd_eval,
    "localize": _cmd_localize,
    "export": _cmd_export,
    "synth": _cmd_synth,
    "demo": _cmd_demo,
    "models": _cmd_models,
}


def main(argv: list[str] | None = None) -> int:
    """Run the ``hgloc`` command line; return the exit status."""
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
    except KeyboardInterrupt:
        print(f"hgloc {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
