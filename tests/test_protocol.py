"""The evaluation protocol: nothing depends on the test split; validation is held out of training."""

from __future__ import annotations

import json
import shutil

import h5py
import helpers
import numpy as np
import pytest
import torch

from hgloc.checkpoint import load_checkpoint
from hgloc.data.shards import ShardDataset
from hgloc.data.splits import TAIL_FRACTION, holdout
from hgloc.errors import HglocError
from hgloc.training.config import TrainConfig
from hgloc.training.train import train

SMALL = helpers.SMALL


def _config(data, scene, out, **kw) -> TrainConfig:
    return helpers.tiny_config(data, scene, out, **{"eval_every": 1, **kw})


def _records(run):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def _scramble_test_poses(data, scene, seed=0) -> None:
    rng = np.random.default_rng(seed)
    for shard in sorted((data / scene).glob("test-*.h5")):
        with h5py.File(shard, "r+") as f:
            n = f["q"].shape[0]
            q = rng.normal(size=(n, 4)).astype(np.float32)
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            q[q[:, 0] < 0] *= -1
            f["q"][...] = q
            f["t"][...] = rng.uniform(-5, 5, size=(n, 3)).astype(np.float32)


def test_no_checkpoint_depends_on_the_test_split(tiny_data, tmp_path):
    data, scene = tiny_data
    other = tmp_path / "scrambled"
    shutil.copytree(data, other)
    _scramble_test_poses(other, scene)
    # Test monitoring on: it is recorded, yet it must not change a single weight.
    a = train(_config(data, scene, tmp_path / "a", monitor_test=True))
    b = train(_config(other, scene, tmp_path / "b", monitor_test=True))
    assert _records(a)[-1]["test"] != _records(b)[-1]["test"]  # the test poses did change
    for name in ("last.pt", "final.pt"):
        wa, wb = load_checkpoint(a / name)["model"], load_checkpoint(b / name)["model"]
        assert wa.keys() == wb.keys()
        for k in wa:
            assert torch.equal(wa[k], wb[k]), (name, k)
    assert not (a / "best.pt").exists() and not (b / "best.pt").exists()
    final = load_checkpoint(a / "final.pt")
    assert final["selected_on"] == "end of schedule" and final["epoch"] == 2
    assert "optimizer" not in final and "optimizer" in load_checkpoint(a / "last.pt")
    assert "val" not in _records(a)[-1]  # "val" only ever means held-out training frames


def test_holdout_rules():
    seq = np.repeat([1, 2, 3], 10)
    frame = np.tile(np.arange(10), 3)
    whole = holdout(seq, frame, "auto")
    assert set(seq[whole.val]) == {3} and set(seq[whole.train]) == {1, 2}
    assert "seq-03 (10 frames)" == whole.description
    two = holdout(seq[:20], frame[:20][::-1].copy(), "auto")  # frame numbers out of order
    k = int(np.ceil(TAIL_FRACTION * 10))
    for s in (1, 2):
        val_frames = sorted(frame[:20][::-1][two.val][seq[two.val] == s])
        assert val_frames == list(range(10 - k, 10))  # a contiguous tail, never interleaved
    assert not set(two.val) & set(two.train) and len(two.val) + len(two.train) == 20
    named = holdout(seq, frame, "seq-1,seq-02")
    assert set(seq[named.val]) == {1, 2}
    assert holdout(seq, frame, "none").val.size == 0
    with pytest.raises(HglocError, match="seq-07 not in the training split"):
        holdout(seq, frame, "seq-7")
    with pytest.raises(HglocError, match="every training frame"):
        holdout(seq, frame, "seq-1,seq-2,seq-3")
    with pytest.raises(HglocError, match="expected none, auto or seq-N"):
        holdout(seq, frame, "10%")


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
    run = train(_config(data, scene, tmp_path / "v", val="auto", epochs=3))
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


def test_bf16_autocast_keeps_pose_and_loss_fp32():
    from hgloc.losses import PoseLoss
    from hgloc.models import build_model

    model = build_model("hourglasssum-pose", weights=None, input_size=(32, 32), **SMALL).train()
    x = torch.randn(4, 3, 32, 32)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        q, t = model(x)
        body = model.encoder(x)[-1]
        loss, parts = PoseLoss(beta=3.0)(q, t, torch.tensor([[1.0, 0, 0, 0]]).expand(4, 4),
                                         torch.zeros(4, 3))  # fmt: skip
    assert body.dtype == torch.bfloat16  # autocast is really on for the body
    assert q.dtype == t.dtype == torch.float32
    assert loss.dtype == parts["loss_t"].dtype == parts["loss_q"].dtype == torch.float32
    model.eval()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        q, t = model(x)
    assert q.dtype == torch.float32 and torch.allclose(q.norm(dim=-1), torch.ones(4))


def test_paper_column_only_for_the_paper_variants():
    from hgloc.paper import paper_row

    base = {"name": "hourglasssum-pose", "fusion": "sum", "head": "conv", "hidden": 64}
    assert paper_row("chess", base) == {
        "method": "HourglassSum-Pose",
        "median_translation_m": 0.15,
        "median_rotation_deg": 6.17,
    }
    assert paper_row("chess", {**base, "fusion": "concat"})["median_rotation_deg"] == 6.53
    assert paper_row("chess", {**base, "fusion": "none"}) is None
    assert paper_row("chess", {**base, "head": "spp"}) is None
    assert paper_row("chess", {"name": "resnet34-pose", "hidden": 64}) is None
    assert paper_row("smokeroom", base) is None


def test_summary_states_its_provenance(tiny_data, tmp_path):
    from hgloc.evaluation.evaluate import evaluate

    data, scene = tiny_data
    run = train(_config(data, scene, tmp_path / "p", val="auto", epochs=1, precision="bf16"))
    final = evaluate(run / "final.pt", data, out=tmp_path / "e1", progress=False)
    assert final["checkpoint_epoch"] == 1 and final["selected_on"] == "end of schedule"
    assert final["precision"] == "bf16" and final["eval_precision"] == "fp32"
    best = evaluate(run / "best.pt", data, progress=False)
    assert best["selected_on"].startswith("validation: ")
    saved = json.loads((tmp_path / "e1" / "summary.json").read_text())
    assert {"checkpoint_epoch", "selected_on", "precision"} <= saved.keys()
