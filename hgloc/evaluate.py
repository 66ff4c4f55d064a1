"""Evaluation of checkpoints on a scene's test split, and the mean-pose baseline.

``evaluate(checkpoint, data, scene=None, out=None) -> dict`` writes, into ``out``:

- ``summary.json`` (always first: a plot that cannot be drawn never costs the numbers),
- ``errors.csv`` (per-frame errors and poses),
- ``predictions.txt`` (the predicted poses in the ``poses`` format of :mod:`hgloc.posefile`:
  ``seq-XX/frame-XXXXXX.color.png qw qx qy qz tx ty tz``, camera-to-world),
- ``cdf.png`` (the paper's Figure 3), ``hist.png`` (Figure 4), ``trajectory.png`` (true paths
  and predicted centres), ``errors_over_time.png`` and, with ``samples``, ``uncertainty.png``
  (plots: :mod:`hgloc.reporting`; see docs/outputs.md),

and returns the summary. None of these files replaces one that hgloc did not write.
:class:`EvalConfig` and :func:`evaluate_many` are ``hgloc eval``: several checkpoints and
scenes, the baseline and one table. ``samples=N`` (``--samples N``) reports the mean pose
of ``N`` Monte Carlo dropout passes and its spread (:mod:`hgloc.uncertainty`).
"""

from __future__ import annotations

import csv
import json
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from hgloc.checkpoint import load_checkpoint, model_from_checkpoint
from hgloc.cliargs import names, option
from hgloc.errors import DataError
from hgloc.geometry import canonical_quaternion
from hgloc.metrics import pose_errors, summarize
from hgloc.reporting import is_our_png, is_our_table, results_table, write_table
from hgloc.utils import (
    DEVICES,
    PROGRESS_MODES,
    atomic_write,
    check_replaceable,
    ensure_dir,
    progress,
    resolve_device,
)

__all__ = [
    "EvalConfig",
    "evaluate",
    "evaluate_many",
    "localize",
    "mean_pose",
    "mean_pose_baseline",
    "output_files",
    "predict",
    "results_table",
]

CSV_HEADER = ("seq", "frame", "translation_error_m", "rotation_error_deg")
SPREAD_COLUMNS = ("translation_spread_m", "rotation_spread_deg")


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
    batch_size: int = option(64, help="evaluation batch size")
    device: str = option("auto", choices=DEVICES, help="evaluation device")
    workers: int = option(0, help="DataLoader worker processes")
    samples: int = option(
        0,
        help="Monte Carlo dropout: N >= 2 stochastic forward passes per image (dropout on, "
        "BatchNorm in eval mode); report their mean pose, its spread, and how well the spread "
        "predicts the error (summary.json 'uncertainty', uncertainty.png); 0 = one plain pass",
    )
    seed: int = option(0, help="seed of the dropout masks with --samples")
    progress: str = option(
        "auto",
        choices=PROGRESS_MODES,
        help="progress display: auto = a bar when stderr is a terminal, else none; bar; lines "
        "(a plain line every 30 s, for logs); off",
    )

    def __post_init__(self):
        fix = object.__setattr__
        fix(
            self,
            "checkpoint",
            tuple(
                Path(c)
                for c in (
                    [self.checkpoint]
                    if isinstance(self.checkpoint, (str, Path))
                    else self.checkpoint
                )
            ),
        )
        fix(self, "data", Path(self.data))
        if isinstance(self.scene, str):
            fix(self, "scene", tuple(names(self.scene)))
        elif self.scene is not None:
            fix(self, "scene", tuple(self.scene))
        for key in ("out", "table"):
            if getattr(self, key) is not None:
                fix(self, key, Path(getattr(self, key)))
        if not self.checkpoint:
            raise ValueError("at least one checkpoint is needed")
        _check_positive("batch_size", self.batch_size)
        _check_samples(self.samples)
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 0:
            raise ValueError(f"workers must be an integer >= 0, got {self.workers!r}")
        if self.device not in DEVICES:
            raise ValueError(f"unknown device {self.device!r}: expected {', '.join(DEVICES)}")
        if self.progress not in PROGRESS_MODES and not isinstance(self.progress, bool):
            raise ValueError(
                f"unknown progress mode {self.progress!r}: expected {', '.join(PROGRESS_MODES)}"
            )

    def jobs(self) -> list[tuple[Path, str | None, Path | None]]:
        """Return ``(checkpoint, scene or None, output folder or None)`` per evaluation."""
        pairs = [(c, s) for c in self.checkpoint for s in (self.scene or [None])]
        if self.out is None or len(pairs) == 1:
            return [(c, s, self.out) for c, s in pairs]
        return [
            (c, s, self.out / f"{i:02d}_{c.parent.name}_{s or 'own'}")
            for i, (c, s) in enumerate(pairs)
        ]


def _check_positive(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")


def _check_samples(samples) -> None:
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 0 or samples == 1:
        raise ValueError(
            f"samples must be 0 (one plain pass) or at least 2 Monte Carlo dropout passes, got {samples!r}"
        )


@torch.no_grad()
def predict(
    model: torch.nn.Module,
    dataset,
    crop_size: tuple[int, int],
    mean: Sequence[float],
    std: Sequence[float],
    device: torch.device,
    batch_size: int = 64,
    workers: int = 0,
    progress: bool | str = False,
    samples: int = 0,
    seed: int = 0,
) -> dict[str, torch.Tensor]:
    """Return predictions over a :class:`~hgloc.data.ShardDataset` with centre crops.

    Returns a dict of CPU tensors: ``q_pred (N, 4)`` (unit, ``w >= 0``; NaN rows for an
    invalid output), ``t_pred (N, 3)``, ``q_true``, ``t_true``, ``seq (N,)``, ``frame (N,)``.
    With ``samples >= 2`` the predicted pose is the mean of that many Monte Carlo dropout
    passes (:func:`hgloc.uncertainty.mc_dropout_forward`, masks from ``seed``) and the dict
    also holds ``t_spread_m (N,)``, ``r_spread_deg (N,)`` and the plain pass's ``q_single``,
    ``t_single``. ``progress``: a :data:`hgloc.utils.PROGRESS_MODES` value or a bool. The
    model is left in eval mode.
    """
    from torch.utils.data import DataLoader

    from hgloc.data.augment import EvalAugment
    from hgloc.uncertainty import mc_dropout_forward, summarize_samples

    _check_samples(samples)
    augment = EvalAugment(tuple(crop_size), mean, std).to(device)
    was_training = model.training
    model.eval()
    keys = ["q_pred", "t_pred", "q_true", "t_true", "seq", "frame"]
    if samples:
        keys += ["t_spread_m", "r_spread_deg", "q_single", "t_single"]
    out: dict[str, list] = {k: [] for k in keys}
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers)
    for batch in progress_bar(loader, progress, "evaluate"):
        x = augment(batch["image"].to(device))
        q, t = model(x)
        q1 = canonical_quaternion(q.float(), invalid="nan").cpu()
        t1 = t.float().cpu()
        if samples:
            m = summarize_samples(*mc_dropout_forward(model, x, samples, seed=seed))
            out["q_pred"].append(m["q"].cpu())
            out["t_pred"].append(m["t"].cpu())
            out["t_spread_m"].append(m["t_spread_m"].cpu())
            out["r_spread_deg"].append(m["r_spread_deg"].cpu())
            out["q_single"].append(q1)
            out["t_single"].append(t1)
        else:
            out["q_pred"].append(q1)
            out["t_pred"].append(t1)
        for k in ("q", "t"):
            out[f"{k}_true"].append(batch[k])
        out["seq"].append(torch.as_tensor(batch["seq"]))
        out["frame"].append(torch.as_tensor(batch["frame"]))
    if was_training:
        model.train()
    if not out["q_pred"]:
        raise DataError("no frames to evaluate (empty split)")
    return {k: torch.cat(v) for k, v in out.items()}


def progress_bar(iterable, mode, desc: str):
    """``hgloc.utils.progress`` over batches (``mode`` a ``--progress`` value or a bool)."""
    return progress(iterable, mode=mode, desc=desc, unit="batch", leave=False)


# -- output files: what may be replaced ------------------------------------------------------


def _head(path, n: int = 4096) -> bytes:
    try:
        with open(path, "rb") as fh:
            return fh.read(n)
    except OSError:
        return b""


def is_our_summary(path) -> bool:
    """Whether ``path`` is a ``summary.json`` that hgloc wrote (a JSON object with ``scene`` and ``frames``)."""
    path = Path(path)
    try:
        if path.stat().st_size > 64 << 20 or not _head(path, 64).lstrip().startswith(b"{"):
            return False
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and "scene" in data and "frames" in data


def is_our_errors_csv(path) -> bool:
    """Whether ``path`` is an ``errors.csv`` that hgloc wrote (its header)."""
    return _head(path, 256).startswith(",".join(CSV_HEADER).encode() + b",")


def is_our_pose_list(path) -> bool:
    """Whether ``path`` is an empty file or a pose list that :func:`hgloc.posefile.read_poses` accepts."""
    from hgloc.errors import HglocError
    from hgloc.posefile import read_poses

    path = Path(path)
    try:
        if path.stat().st_size == 0:
            return True
        if path.stat().st_size > 256 << 20 or b"\0" in _head(path):
            return False
        read_poses(path, format="txt")
    except (OSError, HglocError, ValueError):
        return False
    return True


def output_files(samples: int = 0) -> dict[str, tuple[Callable[[Path], bool], str]]:
    """Return the files :func:`evaluate` writes: ``name -> (is_ours, what)``."""
    png = (is_our_png, "a plot written by hgloc")
    files = {
        "summary.json": (is_our_summary, "an hgloc evaluation summary"),
        "errors.csv": (is_our_errors_csv, "an hgloc errors.csv"),
        "predictions.txt": (is_our_pose_list, "a pose list"),
        "cdf.png": png,
        "hist.png": png,
        "trajectory.png": png,
        "errors_over_time.png": png,
    }
    if samples:
        files["uncertainty.png"] = png
    return files


def check_outputs(out, samples: int = 0) -> None:
    """Check, before any work, that evaluating into folder ``out`` replaces only hgloc's files.

    Raises:
        HglocError: ``out`` cannot be a folder (a file is in the way, no permission), or one
            of the files it would write exists and is something else (it names the file).
    """
    out = Path(out)
    ensure_dir(out, "--out folder", create=False)
    for name, (is_ours, what) in output_files(samples).items():
        path = out / name
        if path.is_dir():
            from hgloc.errors import HglocError

            raise HglocError(f"{path}: is a folder; refusing to replace it with {what}")
        check_replaceable(path, is_ours, what)


def _write_json(path: Path, summary: dict) -> None:
    text = json.dumps(summary, indent=2) + "\n"
    atomic_write(path, lambda p: p.write_text(text), is_ours=is_our_summary,
                 what="an hgloc evaluation summary")  # fmt: skip


def _write_csv(path: Path, pred: dict, t_err, r_err) -> None:
    spread = "t_spread_m" in pred

    def write(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(
                list(CSV_HEADER)
                + [f"q_pred_{c}" for c in "wxyz"]
                + [f"t_pred_{c}" for c in "xyz"]
                + [f"q_true_{c}" for c in "wxyz"]
                + [f"t_true_{c}" for c in "xyz"]
                + (list(SPREAD_COLUMNS) if spread else [])
            )
            for i in range(len(t_err)):
                row = [
                    int(pred["seq"][i]),
                    int(pred["frame"][i]),
                    f"{float(t_err[i]):.6f}",
                    f"{float(r_err[i]):.6f}",
                ]
                for k in ("q_pred", "t_pred", "q_true", "t_true"):
                    row += [f"{float(v):.7f}" for v in pred[k][i]]
                if spread:
                    row += [
                        f"{float(pred['t_spread_m'][i]):.6f}",
                        f"{float(pred['r_spread_deg'][i]):.6f}",
                    ]
                w.writerow(row)

    atomic_write(path, write, is_ours=is_our_errors_csv, what="an hgloc errors.csv")


def frame_name(seq: int, frame: int) -> str:
    """Return the 7-Scenes file name of a frame, ``seq-XX/frame-XXXXXX.color.png``."""
    return f"seq-{int(seq):02d}/frame-{int(frame):06d}.color.png"


def _write_predictions(path: Path, pred: dict) -> int:
    from hgloc.posefile import write_poses

    q, t = pred["q_pred"], pred["t_pred"]
    ok = torch.isfinite(q).all(-1) & torch.isfinite(t).all(-1)
    if not bool(ok.all()):
        warnings.warn(
            f"{path}: {int((~ok).sum())} frame(s) without a finite predicted pose are left out",
            stacklevel=3,
        )
    records = [
        {
            "image": frame_name(pred["seq"][i], pred["frame"][i]),
            "q": q[i].tolist(),
            "t": t[i].tolist(),
        }
        for i in torch.nonzero(ok).flatten().tolist()
    ]
    check_replaceable(path, is_our_pose_list, "a pose list")
    return write_poses(path, records, "cam_to_world", "txt")


# -- evaluation ------------------------------------------------------------------------------


def evaluate(
    checkpoint,
    data,
    scene: str | None = None,
    out=None,
    *,
    batch_size: int = 64,
    device: str = "auto",
    workers: int = 0,
    progress: bool | str = True,
    samples: int = 0,
    seed: int = 0,
) -> dict:
    """Evaluate a checkpoint on the test split of ``scene`` (default: the checkpoint's scene).

    Writes the files of the module docstring into ``out`` (when given; they are checked
    before any work: none replaces a file hgloc did not write) and returns the summary:
    the keys of :func:`hgloc.metrics.summarize` plus ``scene``, ``model``, ``checkpoint``,
    ``pose_estimate`` and ``paper`` (the paper's Table 1 numbers for that scene and method,
    or None), with ``samples >= 2`` an ``uncertainty`` block
    (:func:`hgloc.uncertainty.uncertainty_summary` plus the plain pass's medians), and, in the
    returned dict only, ``outputs``: the files written.

    Raises:
        CheckpointError, DataError: a bad checkpoint, or data that does not fit it.
        HglocError: an output file exists and is not hgloc's (nothing is written then).
        ValueError: ``samples`` is 1 or negative.
    """
    from hgloc.data.shards import ShardDataset

    _check_samples(samples)
    if out is not None:
        out = Path(out)
        check_outputs(out, samples)
    ckpt = load_checkpoint(checkpoint)
    model = model_from_checkpoint(ckpt, checkpoint)
    scene = scene or ckpt["scene"]
    dev = torch.device(resolve_device(device))
    ds = ShardDataset(data, scene, "test")
    if min(ds.image_size) != ckpt["image_size"]:
        raise DataError(
            f"{data}/{scene}: images have smaller side {min(ds.image_size)}, but {checkpoint} "
            f"was trained on smaller side {ckpt['image_size']}"
        )
    pred = predict(
        model.to(dev), ds, tuple(ckpt["crop_size"]), ckpt["stats"]["mean"], ckpt["stats"]["std"], dev,
        batch_size=batch_size, workers=workers, progress=progress, samples=samples, seed=seed,
    )  # fmt: skip
    t_err, r_err = pose_errors(pred["q_pred"], pred["t_pred"], pred["q_true"], pred["t_true"])
    from hgloc.paper import paper_row

    name = ckpt["model_config"].get("name", "model")
    summary = {
        "scene": scene,
        "model": name,
        "model_config": ckpt["model_config"],
        "checkpoint": str(checkpoint),
        "epoch": ckpt.get("epoch"),
        **_provenance(ckpt),
        "pose_estimate": (
            f"mean of {samples} Monte Carlo dropout passes" if samples else "one forward pass"
        ),
        **summarize(t_err, r_err),
        # The translation unit of the prepared data ("m", or "model units" for an unscaled
        # COLMAP model); the paper's row only for 7-Scenes, the data set it reports.
        "dataset": ds.manifest.get("dataset", "7scenes"),
        "units": ds.manifest.get("units", "m"),
        "paper": (
            paper_row(scene, ckpt["model_config"])
            if ds.manifest.get("dataset", "7scenes") == "7scenes"
            else None
        ),
    }
    if samples:
        summary["uncertainty"] = _uncertainty(pred, t_err, r_err, samples, seed)
    if out is not None:
        ensure_dir(out, "--out folder")
        # The summary first: a plot that cannot be drawn never costs the numbers.
        _write_json(out / "summary.json", summary)
        _write_csv(out / "errors.csv", pred, t_err, r_err)
        _write_predictions(out / "predictions.txt", pred)
        from hgloc.reporting import eval_plots

        written = [out / "summary.json", out / "errors.csv", out / "predictions.txt"]
        written += eval_plots(
            out, f"{name} ({scene})", pred, t_err, r_err, summary.get("uncertainty")
        )
        summary["outputs"] = [str(p) for p in written]
    return summary


def _uncertainty(pred: dict, t_err, r_err, samples: int, seed: int) -> dict:
    from hgloc.uncertainty import uncertainty_summary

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

    Raises:
        HglocError: as :func:`evaluate`; ``table`` exists and is not a table hgloc wrote.
    """
    jobs = config.jobs()
    if config.table is not None:
        ensure_dir(config.table.parent, "--table folder", create=False)
        if config.table.is_dir():
            from hgloc.errors import HglocError

            raise HglocError(f"{config.table}: is a folder; --table needs a file name")
        check_replaceable(config.table, is_our_table, "a results table written by hgloc")
    for _, _, out in jobs:
        if out is not None:
            check_outputs(out, config.samples)
    summaries = []
    for ckpt, scene, out in jobs:
        s = evaluate(
            ckpt, config.data, scene, out, batch_size=config.batch_size, device=config.device,
            workers=config.workers, progress=config.progress, samples=config.samples,
            seed=config.seed,
        )  # fmt: skip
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
        write_table(config.table, results_table(summaries))
    return summaries


def _provenance(ckpt: dict) -> dict:
    """Return what a report must say about a checkpoint: which epoch, chosen how, in what precision."""
    train_config = ckpt.get("train_config", {})
    return {
        "checkpoint_epoch": ckpt.get("epoch"),
        "selected_on": ckpt.get("selected_on", "unknown (checkpoint written before hgloc 0.2)"),
        # How the weights were trained; evaluation itself always runs in float32.
        "precision": train_config.get("precision_resolved", "unknown"),
        "eval_precision": "fp32",
    }


def mean_pose(q: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Return the mean pose ``(q (4,), t (3,))`` float32 of poses ``q (N, 4)``, ``t (N, 3)``.

    The mean orientation is the quaternion average of Markley et al. (kornia's
    ``average_quaternions``, sign-invariant); the mean position is the centroid.
    """
    from kornia.geometry.quaternion import Quaternion, average_quaternions

    q_mean = canonical_quaternion(average_quaternions(Quaternion(q.double())).data).float()
    return q_mean, t.double().mean(0).float()


def mean_pose_baseline(data, scene: str) -> dict:
    """Return the summary of predicting the training split's mean pose for every test frame.

    The mean orientation is the quaternion average of Markley et al. (kornia's
    ``average_quaternions``); the mean position is the centroid of the camera centres.
    """
    from hgloc.data.shards import ShardDataset

    q_mean, t_mean = mean_pose(*ShardDataset(data, scene, "train").poses())
    q_test, t_test = ShardDataset(data, scene, "test").poses()
    t_err, r_err = pose_errors(q_mean.expand_as(q_test), t_mean.expand_as(t_test), q_test, t_test)
    return {"scene": scene, "model": "mean-pose", **summarize(t_err, r_err), "paper": None}


# Moved to hgloc.localize (per-file checks, batching); re-exported for existing callers.
from hgloc.localize import localize  # noqa: E402
