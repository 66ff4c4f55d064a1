"""Predictions over a prepared split: :func:`predict`, what eval and training's validation score.

Every pose comes from :class:`hgloc.inference.estimator.PoseEstimator` (the network, the
optional refinement): :func:`predict` runs it over a :class:`~hgloc.data.ShardDataset`'s frames
in batches and gathers the poses with the frames' true poses and numbers.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from hgloc.core.errors import DataError
from hgloc.core.progress import progress
from hgloc.evaluation.uncertainty import check_samples
from hgloc.inference.estimator import Estimate, PoseEstimator

__all__ = ["predict"]


@torch.no_grad()
def predict(
    model: torch.nn.Module,
    dataset,
    crop_size: tuple[int, int],
    mean: Sequence[float],
    std: Sequence[float],
    device: torch.device,
    *,
    batch_size: int = 64,
    workers: int = 0,
    progress: bool | str = False,
    samples: int = 0,
    seed: int = 0,
    refiner=None,
) -> dict[str, torch.Tensor]:
    """Return predictions over a :class:`~hgloc.data.ShardDataset` with centre crops.

    Returns a dict of CPU tensors: ``q_pred (N, 4)`` (unit, ``w >= 0``; NaN rows for an
    invalid output), ``t_pred (N, 3)``, ``q_true``, ``t_true``, ``seq (N,)``, ``frame (N,)``.
    With ``samples >= 2`` the predicted pose is the mean of that many Monte Carlo dropout
    passes (:func:`hgloc.inference.dropout.mc_dropout_forward`, masks from ``seed``) and the dict
    also holds ``t_spread_m (N,)``, ``r_spread_deg (N,)`` and the plain pass's ``q_single``,
    ``t_single``. With a ``refiner`` (:class:`hgloc.refine.Refiner`) the predicted pose is the
    refined one and the dict adds the network's ``q_network``, ``t_network`` and ``refined``
    (a list: one refiner result per frame, None where the network gave no pose) and
    ``refine_seconds`` (0-dim, the refinement's wall time). Every pose
    comes from :class:`hgloc.inference.estimator.PoseEstimator`. ``progress``: a
    :data:`hgloc.core.progress.PROGRESS_MODES` value or a bool. The model is left in eval mode
    (in training mode if it came so).

    Args:
        model: the pose model, returning ``(q, t)`` of normalised crops.
        dataset: the split's frames, a :class:`~hgloc.data.ShardDataset` (uint8 images at the
            stored size, with ``q``, ``t``, ``seq`` and ``frame``).
        crop_size: ``(h, w)`` of the centre crop the model takes, pixels.
        mean: the training scene's RGB mean (0..1 scale), 3 numbers.
        std: its RGB standard deviation, 3 numbers.
        device: where the model runs.
        batch_size: frames per forward pass.
        workers: DataLoader worker processes (0: load in this process).
        progress: a ``--progress`` mode, or a bool (True: ``auto``, False: ``off``).
        samples: 0 (one plain pass) or the number of Monte Carlo dropout passes (at least 2).
        seed: the seed of the dropout masks.
        refiner: refines each valid network pose (:class:`hgloc.refine.Refiner`), or None.

    Raises:
        DataError: the split has no frames.
        ValueError: ``samples`` is 1, negative or too many (:func:`check_samples`).
    """
    from torch.utils.data import DataLoader

    check_samples(samples)
    was_training = model.training
    estimator = PoseEstimator(
        model, crop_size, mean, std, device=device, samples=samples, seed=seed, refiner=refiner
    )
    out: dict[str, list] = {}
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=workers)
    for batch in progress_bar(loader, progress, "evaluate"):
        rows = _rows(estimator(batch["image"]))
        rows.update(
            q_true=batch["q"],
            t_true=batch["t"],
            seq=torch.as_tensor(batch["seq"]),
            frame=torch.as_tensor(batch["frame"]),
        )
        for k, v in rows.items():
            out.setdefault(k, []).append(v)
    if was_training:
        model.train()
    if not out:
        raise DataError("no frames to evaluate (empty split)")
    pred = {k: (sum(v, []) if k == "refined" else torch.cat(v)) for k, v in out.items()}
    if refiner is not None:
        pred["refine_seconds"] = torch.tensor(estimator.refine_seconds)
    return pred


def _rows(est: Estimate) -> dict:
    """The rows of :func:`predict`'s dict of one batch's :class:`Estimate`."""
    rows = {"q_pred": est.q, "t_pred": est.t, **est.spread}
    if est.refined is not None:
        rows.update(q_network=est.q_network, t_network=est.t_network, refined=est.refined)
    return rows


def progress_bar(iterable, mode, desc: str):
    """``hgloc.core.progress.progress`` over batches (``mode`` a ``--progress`` value or a bool).

    Args:
        iterable: the batches (a DataLoader).
        mode: a :data:`hgloc.core.progress.PROGRESS_MODES` value, or a bool (True: ``auto``).
        desc: the label shown before the bar.
    """
    return progress(iterable, mode=mode, desc=desc, unit="batch", leave=False)
