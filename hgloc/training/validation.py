"""Validation during training: errors on held-out training frames and the score that picks best.pt.

The frames come from :func:`hgloc.data.splits.holdout`; the test split is only ever
*monitored* here (``--monitor-test``), never scored. See docs/training.md, "The protocol".
"""

from __future__ import annotations

from torch.utils.data import Subset

from hgloc.data.shards import ShardDataset
from hgloc.data.splits import Holdout
from hgloc.evaluation.baseline import mean_pose
from hgloc.evaluation.predict import predict
from hgloc.metrics import pose_errors, summarize

__all__ = ["Evaluator", "validation_score"]


def validation_score(errors: dict, baseline: dict) -> float:
    """Return the score that picks ``best.pt``: lower is better.

    ``median_t / baseline_median_t + median_r / baseline_median_r``, where the baseline is
    the mean-pose predictor (the training frames' mean pose) on the same validation frames:
    each error is measured against what knowing nothing about the image achieves, so
    neither metres nor degrees dominate. A perfect model scores 0, the mean pose 2.

    Args:
        errors: the model's :func:`errors_summary` on the validation frames.
        baseline: the mean pose's :func:`errors_summary` on the same frames.
    """
    eps = 1e-9
    return errors["median_translation_m"] / max(baseline["median_translation_m"], eps) + errors[
        "median_rotation_deg"
    ] / max(baseline["median_rotation_deg"], eps)


class Evaluator:
    """Errors on the held-out validation frames (with their score) and the monitored test split."""

    def __init__(self, config, full_train: ShardDataset, test_ds, split: Holdout):
        """Set up validation; the mean-pose baseline is measured here, once.

        Args:
            config: the run's configuration (``--eval-every``, ``--monitor-test``, the crop
                size, the number of epochs).
            full_train: the whole training split, held-out frames included.
            test_ds: the test split, evaluated only with ``--monitor-test``.
            split: which training frames are held out (:func:`hgloc.data.splits.holdout`);
                none: no validation.
        """
        self.config, self.split, self.test_ds = config, split, test_ds
        self.val_ds = Subset(full_train, split.val.tolist()) if split.enabled else None
        self.baseline = None
        if split.enabled:
            q, t = full_train.poses()
            q_mean, t_mean = mean_pose(q[split.train], t[split.train])
            qv, tv = q[split.val], t[split.val]
            self.baseline = errors_summary(q_mean.expand_as(qv), t_mean.expand_as(tv), qv, tv)
        self.mean, self.std = full_train.mean, full_train.std

    def due(self, epoch: int) -> bool:
        """Whether to evaluate after ``epoch``: every ``--eval-every`` epochs and at the end.

        Never without validation frames or ``--monitor-test``.

        Args:
            epoch: the epoch just completed (1-based).
        """
        every = self.config.eval_every
        active = self.val_ds is not None or self.config.monitor_test
        return active and (epoch == self.config.epochs or bool(every and epoch % every == 0))

    def __call__(self, model, device) -> dict:
        """Return ``{"val": errors and score, "test": errors}`` of ``model``, each if enabled.

        Args:
            model: the model trained (not a DDP wrapper); left in eval mode.
            device: where the model and the batches are.
        """
        record = {}
        if self.val_ds is not None:
            val = self._run(model, self.val_ds, device)
            val["score"] = validation_score(val, self.baseline)
            record["val"] = val
        if self.config.monitor_test:
            record["test"] = self._run(model, self.test_ds, device)
        return record

    def _run(self, model, ds, device) -> dict:
        pred = predict(model, ds, tuple(self.config.crop_size), self.mean, self.std, device)
        return errors_summary(pred["q_pred"], pred["t_pred"], pred["q_true"], pred["t_true"])


def errors_summary(q_pred, t_pred, q_true, t_true) -> dict:
    """Return the median and mean translation (metres) and rotation (degrees) errors.

    Args:
        q_pred: ``(N, 4)`` predicted quaternions, wxyz.
        t_pred: ``(N, 3)`` predicted camera centres, metres.
        q_true: ``(N, 4)`` true quaternions, wxyz.
        t_true: ``(N, 3)`` true camera centres, metres.

    Returns:
        ``median_translation_m``, ``median_rotation_deg``, ``mean_translation_m`` and
        ``mean_rotation_deg`` of :func:`hgloc.metrics.summarize`.
    """
    s = summarize(*pose_errors(q_pred, t_pred, q_true, t_true))
    keys = (
        "median_translation_m",
        "median_rotation_deg",
        "mean_translation_m",
        "mean_rotation_deg",
    )
    return {k: s[k] for k in keys}
