"""``hgloc eval --truth``: one model's predictions against several ground truths of a scene.

A scene prepared with several pose sets (``hgloc prepare --pose-source original,sfm``, see
:mod:`hgloc.data.prepare.posesets`) has one pose per set for the same test frames; the
predictions are made once and measured against each set. The summary gains a ``truth``
block: ``{"trained_on": source, "sources": {source: summarize(...)}}``
(:func:`hgloc.metrics.summarize`), and ``hgloc eval`` prints one table with a column per
source (:func:`hgloc.reporting.tables.truth_table`).
"""

from __future__ import annotations

import numpy as np

from hgloc.data.prepare.schema import MANIFEST_NAME, pose_sources
from hgloc.data.shards import ShardDataset
from hgloc.errors import DataError
from hgloc.metrics import pose_errors, summarize

__all__ = ["check_truth", "trained_source", "truth_summary"]


def trained_source(ckpt: dict) -> str | None:
    """Return the pose set a checkpoint was trained on (None: written before pose sets)."""
    return (ckpt.get("train_config") or {}).get("pose_source")


def check_truth(ds: ShardDataset, sources) -> None:
    """Check that the scene of ``ds`` has every pose set in ``sources``, before any work.

    Raises:
        DataError: naming the manifest and the sets it has.
    """
    have = pose_sources(ds.manifest)
    missing = [s for s in sources if s not in have]
    if missing:
        raise DataError(
            f"{ds.root / ds.scene / MANIFEST_NAME}: --truth {','.join(missing)}: no such pose "
            f"set (has: {', '.join(have)}; `hgloc prepare --pose-source` stores others)"
        )


def truth_summary(ds: ShardDataset, sources, pred: dict) -> dict:
    """Return the ``truth`` block of predictions ``pred`` (:func:`~hgloc.evaluation.evaluate.predict`
    over ``ds``) measured against each pose set in ``sources`` of the same test frames.

    Raises:
        DataError: a pose set whose frames are not the predictions' (a damaged scene).
    """
    block = {}
    seq, frame = pred["seq"].numpy(), pred["frame"].numpy()
    for source in sources:
        other = ShardDataset(ds.root, ds.scene, ds.split, pose_source=source)
        o_seq, o_frame = other.frame_ids()
        if not (np.array_equal(o_seq, seq) and np.array_equal(o_frame, frame)):
            raise DataError(f"{ds.root / ds.scene}: pose set {source!r} lists other frames")
        q, t = other.poses()
        block[source] = summarize(*pose_errors(pred["q_pred"], pred["t_pred"], q, t))
        other.close()
    return {"trained_on": ds.pose_source, "sources": block}
