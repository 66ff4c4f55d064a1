"""What a recipe compares: :class:`Variant` (a preset, its options, training overrides) and the
training configuration of one variant on one scene (:func:`train_config`), shared by the
in-process runs and the ``--jobs`` children."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from hgloc.training.config import TrainConfig

__all__ = ["SMOKE_MODEL", "SMOKE_TRAIN", "Variant", "train_config"]


@dataclass(frozen=True)
class Variant:
    """One configuration of a comparison: a label, a preset, model options, training overrides."""

    label: str
    model: str = "hourglasssum-pose"
    options: dict = field(default_factory=dict)
    train: dict = field(default_factory=dict)


#: ``--smoke``: training overrides (tiny crops and batches, no ImageNet weights) and model
#: options (a narrow regressor) for a run of seconds.
SMOKE_TRAIN = {
    "crop_size": (32, 32),
    "batch_size": 8,
    "encoder_weights": None,
    "workers": 0,
    "eval_every": 0,
}
SMOKE_MODEL = {"hidden": 64}


def train_config(args, data: Path, scene: str, variant: Variant, run: Path) -> TrainConfig:
    """Return the training configuration of ``variant`` on ``scene`` in ``run`` (resuming a
    ``last.pt`` left there), as the recipe's options give it."""

    options, overrides = dict(variant.options), dict(variant.train)
    if args.smoke:
        options = {**SMOKE_MODEL, **options}
        overrides = {**SMOKE_TRAIN, **overrides}
    weights = None if str(args.encoder_weights).lower() == "none" else args.encoder_weights
    base = dict(
        data=str(data), scene=scene, out=str(run), model=variant.model, model_options=options,
        epochs=args.epochs or (1 if args.smoke else 120), encoder_weights=weights, device=args.device,
        workers=args.workers, seed=args.seed, precision=args.precision, progress=args.progress,
        compile=getattr(args, "compile", False),
    )  # fmt: skip
    given = {"crop_size": args.crop_size, "batch_size": args.batch_size}
    # An interrupted run continues from its last.pt instead of starting over; a folder a
    # run died in before its first last.pt is started afresh.
    resume = (run / "last.pt").exists()
    flags = {"resume": resume, "overwrite": not resume}
    return TrainConfig(
        **{**base, **flags, **overrides, **{k: v for k, v in given.items() if v is not None}}
    )
