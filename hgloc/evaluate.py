"""Evaluation of checkpoints on a scene's test split, single-image localization, and baselines.

``evaluate(checkpoint, data, scene=None, out=None) -> dict`` writes ``summary.json``,
``errors.csv``, ``cdf.png`` (the paper's Figure 3) and ``hist.png`` (Figure 4) and returns
the summary; ``localize(checkpoint, images)`` yields one pose per image file.
"""

from __future__ import annotations

import csv
import json
import warnings
from collections.abc import Sequence
from pathlib import Path

import torch
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from hgloc.checkpoint import load_checkpoint, model_from_checkpoint
from hgloc.errors import DataError
from hgloc.geometry import canonical_quaternion
from hgloc.metrics import format_result, pose_errors, summarize
from hgloc.utils import atomic_write, device_type

__all__ = [
    "evaluate",
    "localize",
    "mean_pose",
    "mean_pose_baseline",
    "predict",
    "results_table",
]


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
    progress: bool = False,
) -> dict[str, torch.Tensor]:
    """Return predictions over a :class:`~hgloc.data.ShardDataset` with centre crops.

    Returns a dict of CPU tensors: ``q_pred (N, 4)`` (unit, ``w >= 0``), ``t_pred (N, 3)``,
    ``q_true``, ``t_true``, ``seq (N,)``, ``frame (N,)``. The model is left in eval mode.
    """
    from hgloc.data.augment import EvalAugment

    augment = EvalAugment(tuple(crop_size), mean, std).to(device)
    was_training = model.training
    model.eval()
    out: dict[str, list] = {k: [] for k in ("q_pred", "t_pred", "q_true", "t_true", "seq", "frame")}
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers)
    for batch in tqdm(loader, desc="evaluate", disable=not progress, leave=False, unit="batch"):
        q, t = model(augment(batch["image"].to(device)))
        out["q_pred"].append(canonical_quaternion(q.float(), invalid="nan").cpu())
        out["t_pred"].append(t.float().cpu())
        for k in ("q", "t"):
            out[f"{k}_true"].append(batch[k])
        out["seq"].append(torch.as_tensor(batch["seq"]))
        out["frame"].append(torch.as_tensor(batch["frame"]))
    if was_training:
        model.train()
    if not out["q_pred"]:
        raise DataError("no frames to evaluate (empty split)")
    return {k: torch.cat(v) for k, v in out.items()}


def _write_csv(path: Path, pred: dict, t_err, r_err) -> None:
    def write(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(
                ["seq", "frame", "translation_error_m", "rotation_error_deg"]
                + [f"q_pred_{c}" for c in "wxyz"]
                + [f"t_pred_{c}" for c in "xyz"]
                + [f"q_true_{c}" for c in "wxyz"]
                + [f"t_true_{c}" for c in "xyz"]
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
                w.writerow(row)

    atomic_write(path, write)


def _plots(out: Path, label: str, t_err, r_err) -> None:
    finite = torch.isfinite(t_err) & torch.isfinite(r_err)
    if not bool(finite.any()):
        warnings.warn(
            f"{out}: no frame has finite errors (the model predicts NaN or inf?): "
            "cdf.png and hist.png are not drawn",
            stacklevel=2,
        )
        return
    if not bool(finite.all()):
        warnings.warn(
            f"{out}: {int((~finite).sum())} frame(s) with non-finite errors are left out of the plots",
            stacklevel=2,
        )
    t_err, r_err = t_err[finite], r_err[finite]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hgloc.metrics import cumulative_curve

    specs = [("translation error (m)", t_err), ("rotation error (deg)", r_err)]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, (xlabel, err) in zip(axes, specs):
        x, frac = cumulative_curve(err, num=300)
        ax.plot(x, frac * 100, label=label)
        ax.set(xlabel=xlabel, ylabel="frames (%)", ylim=(0, 100), xlim=(0, x[-1]))
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right")
    fig.suptitle("cumulative error")
    fig.tight_layout()
    atomic_write(out / "cdf.png", lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, (xlabel, err) in zip(axes, specs[::-1]):
        ax.hist(err.numpy(), bins=40, color="tab:blue", alpha=0.8)
        ax.set(xlabel=xlabel, ylabel="frames")
        ax.grid(alpha=0.3)
    fig.suptitle(f"error histograms: {label}")
    fig.tight_layout()
    atomic_write(out / "hist.png", lambda p: fig.savefig(p, dpi=110, format="png"))
    plt.close(fig)


def evaluate(
    checkpoint,
    data,
    scene: str | None = None,
    out=None,
    *,
    batch_size: int = 64,
    device: str = "auto",
    workers: int = 0,
    progress: bool = True,
) -> dict:
    """Evaluate a checkpoint on the test split of ``scene`` (default: the checkpoint's scene).

    Writes ``summary.json``, ``errors.csv``, ``cdf.png`` and ``hist.png`` into ``out``
    (when given) and returns the summary dict (keys of :func:`hgloc.metrics.summarize` plus
    ``scene``, ``model``, ``checkpoint`` and ``paper``: the paper's Table 1 numbers for
    that scene and method, or None).
    """
    from hgloc.data.shards import ShardDataset

    ckpt = load_checkpoint(checkpoint)
    model = model_from_checkpoint(ckpt, checkpoint)
    scene = scene or ckpt["scene"]
    dev = torch.device(device_type(device))
    ds = ShardDataset(data, scene, "test")
    if min(ds.image_size) != ckpt["image_size"]:
        raise DataError(
            f"{data}/{scene}: images have smaller side {min(ds.image_size)}, but {checkpoint} "
            f"was trained on smaller side {ckpt['image_size']}"
        )
    pred = predict(
        model.to(dev), ds, tuple(ckpt["crop_size"]), ckpt["stats"]["mean"], ckpt["stats"]["std"], dev,
        batch_size=batch_size, workers=workers, progress=progress,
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
        **summarize(t_err, r_err),
        "paper": paper_row(scene, ckpt["model_config"]),
    }
    if out is not None:
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        _write_csv(out / "errors.csv", pred, t_err, r_err)
        # The summary first: a plot that cannot be drawn never costs the numbers.
        atomic_write(
            out / "summary.json", lambda p: p.write_text(json.dumps(summary, indent=2) + "\n")
        )
        _plots(out, f"{name} ({scene})", t_err, r_err)
    return summary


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


def results_table(summaries: Sequence[dict]) -> str:
    """Return a markdown table of summaries: measured medians beside the paper's Table 1 row."""
    lines = [
        "| scene | model | frames | measured | paper | within 0.25 m, 10° |",
        "| --- | --- | ---: | --- | --- | ---: |",
    ]
    for s in summaries:
        paper = s.get("paper")
        ref = (
            format_result(paper["median_translation_m"], paper["median_rotation_deg"])
            if paper
            else "—"
        )
        acc = s["accuracy"].get("0.25m_10deg")
        lines.append(
            f"| {s['scene']} | {s['model']} | {s['frames']} | "
            f"{format_result(s['median_translation_m'], s['median_rotation_deg'])} | {ref} | "
            f"{'—' if acc is None else f'{100 * acc:.1f}%'} |"
        )
    return "\n".join(lines) + "\n"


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
