"""What a recipe compares: :class:`Variant`, and one variant's training on one scene.

A :class:`Variant` is a preset, its options and training overrides; :func:`train_config` is
the training configuration of one variant on one scene, shared by the in-process runs and
the ``--jobs`` children.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

from hgloc.training.config import TrainConfig

__all__ = ["SMOKE_EPOCHS", "SMOKE_MODEL", "SMOKE_TRAIN", "Variant", "seed_runs", "train_config"]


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
#: ``--smoke``: epochs per run unless ``--epochs`` is given.
SMOKE_EPOCHS = 1


def train_config(config, data: Path, scene: str, variant: Variant, run: Path) -> TrainConfig:
    """Return the training configuration of ``variant`` on ``scene`` in ``run``.

    The configuration resumes a ``last.pt`` left in ``run`` (else starts afresh, replacing
    the run's files there: ``overwrite``), as the recipe's options give it. A crop or batch
    size or an encoder given on the command line wins over the variant's and ``--smoke``'s.

    Args:
        config: the recipe's :class:`~hgloc.experiments.recipe.RecipeConfig`.
        data: the prepared dataset folder.
        scene: the scene to train on.
        variant: its preset, model options and training overrides.
        run: the run folder (the training's ``out``).
    """
    options, overrides = dict(variant.options), dict(variant.train)
    if config.smoke:
        options = {**SMOKE_MODEL, **options}
        overrides = {**SMOKE_TRAIN, **overrides}
    if getattr(config, "encoder", None) is not None:  # --encoder: every variant's
        options["encoder"] = config.encoder
    base = dict(
        data=str(data),
        scene=scene,
        out=str(run),
        model=variant.model,
        model_options=options,
        epochs=config.resolved_epochs(),
        encoder_weights=config.resolved_encoder_weights(),
        crop_size=config.resolved_crop_size(),
        batch_size=config.resolved_batch_size(),
        device=config.device,
        workers=config.workers,
        seed=config.seed,
        beta=config.beta,
        precision=config.precision,
        progress=config.progress,
        compile=config.compile,
    )
    given = {"crop_size": config.crop_size, "batch_size": config.batch_size}
    # An interrupted run continues from its last.pt instead of starting over; a folder a
    # run died in before its first last.pt is started afresh.
    resume = (run / "last.pt").exists()
    flags = {"resume": resume, "overwrite": not resume}
    return TrainConfig(
        **{**base, **flags, **overrides, **{k: v for k, v in given.items() if v is not None}}
    )


def seed_runs(config, variants, scenes) -> list[tuple[Variant, str, Path, int]]:
    """Return ``(variant, scene, run, seed)`` for every run of a recipe, seeds innermost.

    ``--seeds N`` runs seeds ``--seed`` .. ``--seed + N - 1``: with N > 1 each variant
    carries its seed as a training override and runs in ``OUT/runs/<label>/<scene>/seed-K``;
    with N = 1 in ``OUT/runs/<label>/<scene>`` (the folders of recipes before ``--seeds``).

    Args:
        config: the recipe's :class:`~hgloc.experiments.recipe.RecipeConfig` (its ``out``,
            ``seed`` and ``seeds``).
        variants: the variants to run.
        scenes: the scenes to run each on.
    """
    runs = []
    for v in variants:
        for scene in scenes:
            base = config.out / "runs" / v.label / scene
            if config.seeds == 1:
                runs.append((v, scene, base, config.seed))
                continue
            for k in range(config.seed, config.seed + config.seeds):
                seeded = dataclasses.replace(v, train={**v.train, "seed": k})
                runs.append((seeded, scene, base / f"seed-{k}", k))
    return runs
