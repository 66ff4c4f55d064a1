"""Evaluation of checkpoints on a scene's test split, and the mean-pose baseline.

``evaluate(EvalConfig(checkpoint=..., data=..., out=...)) -> dict`` writes, into ``out``:

- ``summary.json`` (always first: a plot that cannot be drawn never costs the numbers),
- ``errors.csv`` (per-frame errors and poses),
- ``predictions.txt`` (the predicted poses in the ``poses`` format of :mod:`hgloc.data.readers.posefile`:
  ``seq-XX/frame-XXXXXX.color.png qw qx qy qz tx ty tz``, camera-to-world),
- ``cdf.png`` (the paper's Figure 3), ``hist.png`` (Figure 4), ``trajectory.png`` (true paths
  and predicted centres), ``errors_over_time.png`` and, with ``samples``, ``uncertainty.png``
  (plots: :mod:`hgloc.reporting.plots`; see docs/outputs.md),

and returns the summary. None of these files replaces one that hgloc did not write
(the files, their writers and recognisers: :mod:`hgloc.evaluation.outputs`).
:class:`EvalConfig` and :func:`evaluate_many` are ``hgloc eval``: several checkpoints and
scenes, the baseline and one table. ``samples=N`` (``--samples N``) reports the mean pose
of ``N`` Monte Carlo dropout passes and its spread (:mod:`hgloc.evaluation.uncertainty`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from hgloc.checkpoint import load_checkpoint, model_from_checkpoint, trained_pose_source
from hgloc.core.atomic import ensure_dir
from hgloc.core.devices import DEVICES, resolve_device
from hgloc.core.errors import DataError, HglocError
from hgloc.core.options import at_least, check_fields, names, option
from hgloc.core.ownership import check_owned
from hgloc.core.progress import as_mode, progress_option
from hgloc.data.readers.formats import DEFAULT_FORMAT, find_format
from hgloc.data.shards import ShardDataset
from hgloc.evaluation.baseline import mean_pose_baseline
from hgloc.evaluation.outputs import (
    check_outputs,
    write_errors,
    write_predictions,
    write_summary,
)
from hgloc.evaluation.predict import predict
from hgloc.evaluation.truth import check_truth, truth_summary
from hgloc.evaluation.uncertainty import (
    check_samples,
    samples_option,
    seed_option,
    uncertainty_summary,
)
from hgloc.inference.refinement import (
    features_option,
    max_keypoints_option,
    min_inliers_option,
    references_option,
    refinement_summary,
    settings_refiner,
)
from hgloc.metrics import pose_errors, summarize
from hgloc.paper import paper_note, paper_row
from hgloc.reporting.plots import eval_plots
from hgloc.reporting.tables import results_table, truth_table, write_table

__all__ = [
    "EvalConfig",
    "evaluate",
    "evaluate_many",
]


@dataclass(frozen=True)
class EvalConfig:
    """``hgloc eval``: checkpoints x scenes, each evaluated on its test split.

    With several checkpoints or scenes, job ``i`` writes into ``OUT/<i>_<run>_<scene>``
    (``<run>`` the checkpoint's folder name, ``<scene>`` ``own`` for the checkpoint's own).
    """

    checkpoint: tuple[Path, ...] = option(nargs="+", help="checkpoint file(s) (best.pt or last.pt)")
    data: Path = option(help="folder written by 'hgloc prepare'")
    scene: tuple[str, ...] | None = option(
        None, parse=names, help="scene name(s) (default: each checkpoint's own scene)"
    )
    out: Path | None = option(
        None,
        help="output folder for summary.json, errors.csv, predictions.txt, cdf.png, hist.png, "
        "trajectory.png, errors_over_time.png (and uncertainty.png with --samples)",
    )
    table: Path | None = option(None, help="also write one markdown table of all results here")
    baseline: bool = option(False, help="add the mean-pose baseline's row for each scene")
    batch_size: int = option(
        64, check=at_least(1, "a positive integer"), help="evaluation batch size"
    )
    device: str = option("auto", choices=DEVICES, help="evaluation device")
    workers: int = option(
        0, check=at_least(0, "an integer >= 0"), help="DataLoader worker processes"
    )
    samples: int = samples_option(
        " (dropout on, BatchNorm in eval mode); report their mean pose, its spread, and how "
        "well the spread predicts the error (summary.json 'uncertainty', uncertainty.png)"
    )
    seed: int = seed_option()
    truth: tuple[str, ...] | None = option(
        None,
        parse=names,
        help="also measure against these pose sets of the scene, comma-separated (prepare "
        "--pose-source: original, dslam, sfm), one table column each and summary.json "
        "'truth'; the main result is always the set the model was trained on",
    )
    refine: bool = option(
        False,
        help="also refine every pose against the scene's training frames' RGB-D (prepare "
        "--depth; hgloc.refine): summary.json, errors.csv and the table give the refined and "
        "the network's results, estimates.txt the refined poses, estimates_network.txt the "
        "network's",
    )
    features: str = features_option()
    references: int = references_option()
    max_keypoints: int = max_keypoints_option()
    min_inliers: int = min_inliers_option()
    progress: str = progress_option()

    def __post_init__(self):
        """Normalise the fields (paths, comma-separated names, the progress mode) and check them.

        Raises:
            ValueError: no checkpoint, a bad ``samples``, or a field its option refuses.
        """
        fix = object.__setattr__
        ckpts = [self.checkpoint] if isinstance(self.checkpoint, (str, Path)) else self.checkpoint
        fix(self, "checkpoint", tuple(Path(c) for c in ckpts))
        fix(self, "data", Path(self.data))
        if isinstance(self.scene, str):
            fix(self, "scene", tuple(names(self.scene)))
        elif self.scene is not None:
            fix(self, "scene", tuple(self.scene))
        if isinstance(self.truth, str):
            fix(self, "truth", tuple(names(self.truth)))
        elif self.truth is not None:
            fix(self, "truth", tuple(self.truth))
        for key in ("out", "table"):
            if getattr(self, key) is not None:
                fix(self, key, Path(getattr(self, key)))
        if not self.checkpoint:
            raise ValueError("at least one checkpoint is needed")
        check_samples(self.samples)
        fix(self, "progress", as_mode(self.progress))
        check_fields(self, by="field")  # batch_size, workers, device: their option(check=...)

    def jobs(self) -> list[tuple[Path, str | None, Path | None]]:
        """Return ``(checkpoint, scene or None, output folder or None)`` per evaluation."""
        pairs = [(c, s) for c in self.checkpoint for s in (self.scene or [None])]
        if self.out is None or len(pairs) == 1:
            return [(c, s, self.out) for c, s in pairs]
        return [
            (c, s, self.out / f"{i:02d}_{c.parent.name}_{s or 'own'}")
            for i, (c, s) in enumerate(pairs)
        ]


# -- evaluation ------------------------------------------------------------------------------


def evaluate(config: EvalConfig) -> dict:
    """Evaluate ``config``'s checkpoint on the test split of one scene (default: its own).

    ``config`` names one checkpoint and at most one scene (:func:`evaluate_many` runs
    several); its ``table`` and ``baseline`` are :func:`evaluate_many`'s. Writes the files of
    the module docstring into ``config.out`` (when given; they are checked before any work:
    none replaces a file hgloc did not write) and returns the summary: the keys of
    :func:`hgloc.metrics.summarize` plus ``scene``, ``model``, ``checkpoint``,
    ``pose_estimate`` and ``paper`` (the paper's Table 1 numbers for that scene and method,
    or None), with ``samples >= 2`` an ``uncertainty`` block
    (:func:`hgloc.evaluation.uncertainty.uncertainty_summary` plus the plain pass's medians), and, in the
    returned dict only, ``outputs``: the files written.

    Args:
        config: one checkpoint and at most one scene (its ``out`` None: no files written).

    Raises:
        CheckpointError, DataError: a bad checkpoint, or data that does not fit it.
        HglocError: an output file exists and is not hgloc's (nothing is written then).
        ValueError: several checkpoints or scenes in ``config``.
    """
    jobs = config.jobs()
    if len(jobs) != 1:
        raise ValueError(
            f"evaluate() takes one checkpoint and at most one scene, got {len(jobs)} "
            "evaluations: use evaluate_many()"
        )
    ((checkpoint, scene, out),) = jobs
    if out is not None:
        check_outputs(out, config.samples, refine=config.refine)
    ckpt = load_checkpoint(checkpoint)
    model = model_from_checkpoint(ckpt, checkpoint)
    scene = scene or ckpt["scene"]
    dev = torch.device(resolve_device(config.device))
    ds = _test_split(config.data, scene, ckpt, checkpoint)
    if config.truth:
        check_truth(ds, config.truth)
    refiner = _refiner(config, scene, ds) if config.refine else None
    pred = predict(
        model.to(dev),
        ds,
        tuple(ckpt["crop_size"]),
        ckpt["stats"]["mean"],
        ckpt["stats"]["std"],
        dev,
        batch_size=config.batch_size,
        workers=config.workers,
        progress=config.progress,
        samples=config.samples,
        seed=config.seed,
        refiner=refiner,
    )
    t_err, r_err = pose_errors(pred["q_pred"], pred["t_pred"], pred["q_true"], pred["t_true"])
    summary = _summary(ckpt, checkpoint, scene, ds.manifest, t_err, r_err, config.samples)
    summary["pose_source"] = ds.pose_source  # the set scored against: the one trained on
    if refiner is not None:
        summary["pose_estimate"] += ", refined against the training frames' RGB-D"
        summary["refinement"] = _refinement(pred, refiner)
    if config.samples:
        summary["uncertainty"] = _uncertainty(pred, t_err, r_err, config.samples, config.seed)
    if config.truth:
        summary["truth"] = truth_summary(ds, config.truth, pred)
    if out is not None:
        summary["outputs"] = [str(p) for p in _write_outputs(out, summary, pred, t_err, r_err)]
    return summary


def _refiner(config: EvalConfig, scene: str, ds: ShardDataset):
    """The refiner of ``--refine``: the scene's training split in the test split's pose set."""
    return settings_refiner(config.data, scene, ds.pose_source, config)


def _refinement(pred: dict, refiner) -> dict:
    """The summary's ``refinement`` block: what was refined, the settings, the network's result."""
    t_net, r_net = pose_errors(pred["q_network"], pred["t_network"], pred["q_true"], pred["t_true"])
    refs = refiner.references
    return {
        **refinement_summary(pred["refined"], float(pred["refine_seconds"])),
        "settings": {
            **dataclasses.asdict(refiner.config),
            "features": refs.extractor.kind,
            "max_keypoints": refs.extractor.max_keypoints,
            "reference_frames": len(refs),
        },
        "network": summarize(t_net, r_net),
    }


def _test_split(data, scene: str, ckpt: dict, checkpoint) -> ShardDataset:
    """Return the test split of ``scene`` in the pose set the checkpoint was trained on.

    That is ``original`` for a checkpoint from before pose sets; the split is checked to have
    the checkpoint's smaller side.
    """
    ds = ShardDataset(data, scene, "test", pose_source=trained_pose_source(ckpt))
    if min(ds.image_size) != ckpt["image_size"]:
        raise DataError(
            f"{data}/{scene}: images have smaller side {min(ds.image_size)}, but {checkpoint} "
            f"was trained on smaller side {ckpt['image_size']}"
        )
    return ds


def _summary(ckpt: dict, checkpoint, scene: str, manifest: dict, t_err, r_err, samples: int):
    """Return the summary of one evaluation (without its uncertainty block and outputs)."""
    # The translation unit of the prepared data ("m", or "model units" for an unscaled
    # COLMAP model); the paper's row only for 7-Scenes, the data set it reports.
    dataset = manifest.get("dataset", DEFAULT_FORMAT)
    return {
        "scene": scene,
        "model": ckpt["model_config"].get("name", "model"),
        "model_config": ckpt["model_config"],
        "checkpoint": str(checkpoint),
        "epoch": ckpt.get("epoch"),
        **_provenance(ckpt),
        "pose_estimate": (
            f"mean of {samples} Monte Carlo dropout passes" if samples else "one forward pass"
        ),
        **summarize(t_err, r_err),
        "dataset": dataset,
        "units": manifest.get("units", "m"),
        **_paper_block(ckpt, scene, manifest, dataset),
    }


def _paper_block(ckpt: dict, scene: str, manifest: dict, dataset: str) -> dict:
    """Return the summary's block on the paper's numbers and the checkpoint's beta.

    The keys: ``paper`` (the paper's row, only for the paper's own variant on 7-Scenes),
    ``paper_note`` (why a Table 1 scene has none), ``beta``, ``beta_source`` and, for a beta
    derived from the paper's test results, ``beta_note``.
    """
    train = ckpt.get("train_config") or {}
    args = (scene, ckpt["model_config"], train, manifest)
    fmt = find_format(dataset)
    paper = fmt is not None and fmt.paper  # the paper's data set (descriptor.paper)
    block = {"paper": paper_row(*args) if paper else None}
    note = paper_note(*args) if paper else None
    if note:
        block["paper_note"] = note
    if "beta_source" in train:
        block.update(beta=train.get("beta"), beta_source=train["beta_source"])
        if train.get("beta_note"):
            block["beta_note"] = train["beta_note"]
    return block


def _write_outputs(out: Path, summary: dict, pred: dict, t_err, r_err) -> list[Path]:
    """Write an evaluation's files into ``out``; return them."""
    ensure_dir(out, "--out folder")
    # The summary first: a plot that cannot be drawn never costs the numbers.
    write_summary(out / "summary.json", summary)
    write_errors(out / "errors.csv", pred, t_err, r_err)
    dataset = summary.get("dataset", DEFAULT_FORMAT)  # names the frames (12-Scenes: data/...)
    write_predictions(out / "predictions.txt", pred, dataset=dataset)
    write_predictions(out / "estimates.txt", pred, "world_to_cam", warn=False, dataset=dataset)
    names = ["summary.json", "errors.csv", "predictions.txt", "estimates.txt"]
    if "q_network" in pred:
        network = {**pred, "q_pred": pred["q_network"], "t_pred": pred["t_network"]}
        write_predictions(
            out / "estimates_network.txt", network, "world_to_cam", warn=False, dataset=dataset
        )
        names.append("estimates_network.txt")
    written = [out / name for name in names]
    title = f"{summary['model']} ({summary['scene']})"
    return written + eval_plots(out, title, pred, t_err, r_err, summary.get("uncertainty"))


def _uncertainty(pred: dict, t_err, r_err, samples: int, seed: int) -> dict:
    block = uncertainty_summary(
        t_err, r_err, pred["t_spread_m"], pred["r_spread_deg"], samples=samples, seed=seed
    )
    t1, r1 = pose_errors(pred["q_single"], pred["t_single"], pred["q_true"], pred["t_true"])
    single = summarize(t1, r1)
    block["single_pass"] = {
        k: single[k] for k in ("median_translation_m", "median_rotation_deg", "invalid_frames")
    }
    return block


def evaluate_many(
    config: EvalConfig, on_result: Callable[[dict], None] | None = None
) -> list[dict]:
    """Run ``hgloc eval``: every checkpoint x scene of ``config``, the baselines, the table.

    Every output (folders, files, the table) is checked before the first evaluation, so a
    path that would replace a file hgloc did not write (``--table RUN/final.pt``) fails at
    once and touches nothing. ``on_result(summary)`` is called after each evaluation and
    each baseline (the CLI prints there). Returns the summaries in that order: one per job
    (:func:`evaluate`), then with ``baseline`` one per scene (:func:`mean_pose_baseline`).

    Args:
        config: the checkpoints, scenes and outputs of ``hgloc eval``.
        on_result: called with each summary as soon as it is made, or None.

    Raises:
        HglocError: as :func:`evaluate`; ``table`` exists and is not a table hgloc wrote.
    """
    jobs = config.jobs()
    if config.table is not None:
        ensure_dir(config.table.parent, "--table folder", create=False)
        if config.table.is_dir():
            raise HglocError(f"{config.table}: is a folder; --table needs a file name")
        check_owned(
            [config.table], what="a results table written by hgloc", hint="choose another --table"
        )
    for _, _, out in jobs:
        if out is not None:
            check_outputs(out, config.samples)
    summaries = []
    for ckpt, scene, out in jobs:
        one = dataclasses.replace(
            config,
            checkpoint=(ckpt,),
            scene=None if scene is None else (scene,),
            out=out,
            table=None,
            baseline=False,
        )
        s = evaluate(one)
        summaries.append(s)
        if on_result is not None:
            on_result(s)
    if config.baseline:
        for scene in dict.fromkeys(s["scene"] for s in summaries):
            b = mean_pose_baseline(config.data, scene)
            summaries.append(b)
            if on_result is not None:
                on_result(b)
    if config.table is not None:
        ensure_dir(config.table.parent, "--table folder")
        text = results_table(summaries)
        if config.truth:
            text += "\n" + truth_table(summaries)
        write_table(config.table, text)
    return summaries


def _provenance(ckpt: dict) -> dict:
    """Return what a report must say of a checkpoint: which epoch, chosen how, what precision."""
    train_config = ckpt.get("train_config", {})
    block = {
        "checkpoint_epoch": ckpt.get("epoch"),
        "selected_on": ckpt.get("selected_on", "unknown (checkpoint written before hgloc 0.2)"),
        # How the weights were trained; evaluation itself always runs in float32.
        "precision": train_config.get("precision_resolved", "unknown"),
        "eval_precision": "fp32",
    }
    if train_config.get("novel_views"):  # trained with warped views (hgloc train --novel-views)
        keys = ("novel_views", "view_shift", "view_rot", "view_min_valid")
        block["novel_views"] = {k: train_config.get(k) for k in keys}
    return block
