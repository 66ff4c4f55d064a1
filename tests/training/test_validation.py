"""hgloc.training.validation: held-out validation, its score, and best.pt."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hgloc.checkpoint import load_checkpoint
from hgloc.data.shards import ShardDataset
from hgloc.data.splits import TAIL_FRACTION, holdout
from hgloc.training.train import train
from tests import helpers

_config = helpers.small_config
_records = helpers.metrics_records


def test_best_checkpoint_written_even_if_validation_is_nan(tiny_data, tmp_path, monkeypatch):
    import hgloc.training.validation as validation

    data, scene = tiny_data
    nan = {
        k: float("nan")
        for k in (
            "median_translation_m",
            "median_rotation_deg",
            "mean_translation_m",
            "mean_rotation_deg",
        )
    }
    monkeypatch.setattr(validation.Evaluator, "_run", lambda *a, **k: dict(nan))
    run = train(_config(data, scene, tmp_path / "n", epochs=2, eval_every=1, val="auto"))
    assert load_checkpoint(run / "best.pt")["epoch"] == 2


_protocol_config = helpers.protocol_config


def test_val_auto_never_trains_on_a_held_out_frame(tiny_data, tmp_path, monkeypatch):
    import hgloc.training.loop as loop_module

    data, scene = tiny_data
    full = ShardDataset(data, scene, "train")
    seq, frame = full.frame_ids()
    seen = []
    real_loader = loop_module.epoch_loader

    def spy(ds, *args, **kwargs):
        seen.append(ds)
        return real_loader(ds, *args, **kwargs)

    monkeypatch.setattr(loop_module, "epoch_loader", spy)
    run = train(_protocol_config(data, scene, tmp_path / "v", val="auto", epochs=3))
    trained = set(np.asarray(seen[0].indices).tolist())
    split = holdout(seq, frame, "auto")
    assert trained == set(split.train.tolist())
    assert not trained & set(split.val.tolist())
    ids = {(int(seq[i]), int(frame[i])) for i in split.val}
    # The tiny scene has two training sequences: the last 15% of each is held out.
    for s in set(seq.tolist()):
        tail = sorted(frame[seq == s])[-int(np.ceil(TAIL_FRACTION * (seq == s).sum())) :]
        assert {(s, int(f)) for f in tail} <= ids
    recs = _records(run)
    scores = [r["val"]["score"] for r in recs]
    best = load_checkpoint(run / "best.pt")
    assert best["epoch"] == recs[int(np.argmin(scores))]["epoch"]
    assert best["best_val_score"] == pytest.approx(min(scores))
    assert best["selected_on"].startswith("validation: last 15% of seq-01,seq-02 (")
    config = json.loads((run / "config.json").read_text())
    assert config["validation"] == split.description


def test_validation_score_is_relative_to_the_mean_pose():
    from hgloc.training.validation import validation_score

    base = {"median_translation_m": 2.0, "median_rotation_deg": 40.0}
    assert validation_score(base, base) == pytest.approx(2.0)
    half = {"median_translation_m": 1.0, "median_rotation_deg": 20.0}
    assert validation_score(half, base) == pytest.approx(1.0)
