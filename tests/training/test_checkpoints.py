"""The checkpoint policy: when last.pt is due, when best.pt improves, the mid-epoch position."""

from __future__ import annotations

import math
import time

import pytest
import torch

from hgloc.core.errors import CheckpointError
from hgloc.training.checkpoints import Checkpoints, Stop, Trained, read_position, stop_position
from hgloc.training.config import TrainConfig
from hgloc.training.distributed import DistInfo


def cfg(**kw) -> TrainConfig:
    return TrainConfig(data="d", scene="s", out="o", **kw)


def ckpts(tmp_path, **kw) -> Checkpoints:
    return Checkpoints(out=tmp_path, full_config={}, stats={}, validation="seq-2", **kw)


def test_trained_collects_the_optimised_parameters():
    net, extra = torch.nn.Linear(2, 2), torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.SGD([{"params": net.parameters()}, {"params": [extra]}], lr=0.1)
    sched = torch.optim.lr_scheduler.StepLR(opt, 1)
    t = Trained(net=net, model=net, loss_fn=torch.nn.Identity(), opt=opt, sched=sched)
    assert [tuple(p.shape) for p in t.params] == [(2, 2), (2,), (1,)]
    assert t.params[2] is extra


def test_defaults(tmp_path):
    c = ckpts(tmp_path)
    assert c.best == math.inf and c.saved is None and c.saved_at == 0.0


def test_due_at_the_last_epoch_and_every_save_every(tmp_path):
    c = ckpts(tmp_path, saved_at=time.monotonic())
    config = cfg(epochs=10, save_every=3, save_every_min=1e6)
    assert [e for e in range(1, 11) if c.due(config, e)] == [3, 6, 9, 10]
    assert [e for e in range(1, 11) if c.due(cfg(epochs=10, save_every_min=1e6), e)] == [10]


def test_due_after_save_every_min(tmp_path):
    c = ckpts(tmp_path, saved_at=time.monotonic() - 120)
    assert c.due(cfg(epochs=10, save_every_min=1.5), 1)
    assert not c.due(cfg(epochs=10, save_every_min=3), 1)
    assert c.due(cfg(epochs=10, save_every_min=0), 1)  # 0 = every epoch


def test_improved_needs_a_validation(tmp_path):
    c = ckpts(tmp_path)
    assert not c.improved(cfg(epochs=3), {"loss": 1.0}, 3)
    assert c.best == math.inf


def test_improved_on_a_lower_score(tmp_path):
    c, config = ckpts(tmp_path), cfg(epochs=5)
    assert c.improved(config, {"val": {"score": 2.0}}, 1) and c.best == 2.0
    assert not c.improved(config, {"val": {"score": 2.5}}, 2) and c.best == 2.0
    assert not c.improved(config, {"val": {"score": 2.0}}, 3)  # equal is not better
    assert c.improved(config, {"val": {"score": 1.0}}, 4) and c.best == 1.0


def test_non_finite_scores_never_improve_but_the_last_epoch_writes_one(tmp_path):
    c, config = ckpts(tmp_path), cfg(epochs=2)
    assert not c.improved(config, {"val": {"score": math.nan}}, 1)
    assert c.improved(config, {"val": {"score": math.nan}}, 2)  # no best.pt yet
    assert c.best == math.inf
    (tmp_path / "best.pt").touch()
    assert not c.improved(config, {"val": {"score": math.inf}}, 2)


def stopped(step=3, steps=10) -> Stop:
    return Stop(step=step, steps=steps, sums=torch.tensor([1.5, 2.5]), seen=24, elapsed=9.0)


def test_stop_position_single_process():
    torch.manual_seed(5)
    pos = stop_position(4, stopped(), cfg(batch_size=8, seed=2), DistInfo(), torch.device("cpu"))
    keys = ("epoch", "step", "steps", "elapsed", "world", "batch_size", "seed")
    assert {k: pos[k] for k in keys} == {
        "epoch": 5,
        "step": 3,
        "steps": 10,
        "elapsed": 9.0,
        "world": 1,
        "batch_size": 8,
        "seed": 2,
    }
    (rank,) = pos["ranks"]
    assert torch.equal(rank["cpu_rng"], torch.get_rng_state())
    assert rank["cuda_rng"] is None and rank["seen"] == 24
    assert torch.equal(rank["sums"], torch.tensor([1.5, 2.5]))


def test_stop_is_an_exception():
    with pytest.raises(Stop) as info:
        raise stopped()
    assert info.value.step == 3


def write_position(tmp_path, config, **change):
    pos = stop_position(1, stopped(), config, DistInfo(), torch.device("cpu"))
    pos.update(change)
    path = tmp_path / "last.pt"
    torch.save({"position": pos, "weights": torch.zeros(3)}, path)
    return path


def test_read_position_round_trip(tmp_path):
    config = cfg(batch_size=8, seed=1)
    got = read_position(write_position(tmp_path, config), config, DistInfo())
    assert {k: got[k] for k in ("epoch", "step", "steps", "elapsed", "seen")} == {
        "epoch": 2,
        "step": 3,
        "steps": 10,
        "elapsed": 9.0,
        "seen": 24,
    }
    assert torch.equal(got["sums"], torch.tensor([1.5, 2.5]))
    assert got["cuda_rng"] is None and got["cpu_rng"].dtype == torch.uint8


def test_read_position_at_an_epoch_end_is_none(tmp_path):
    torch.save({"epoch": 3}, tmp_path / "last.pt")
    assert read_position(tmp_path / "last.pt", cfg(), DistInfo()) is None


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (
            {"batch_size": 16},
            "a run with --batch-size 16; continuing it exactly needs the same, not --batch-size 8",
        ),
        ({"seed": 4}, "a run with --seed 4; .* not --seed 1"),
        ({"world": 2}, r"a run with 2 process\(es\); .* not 1 process\(es\)"),
    ],
)
def test_read_position_refuses_another_setup(tmp_path, change, words):
    config = cfg(batch_size=8, seed=1)
    path = write_position(tmp_path, config, **change)
    with pytest.raises(
        CheckpointError,
        match=rf"--resume: .*last.pt stopped in the middle of "
        rf"epoch 2 \(step 3/10\) of {words}",
    ):
        read_position(path, config, DistInfo())


def test_read_position_refuses_another_pose_set_at_any_resume(tmp_path):
    path = tmp_path / "last.pt"
    torch.save({"epoch": 3, "train_config": {"pose_source": "sfm"}}, path)  # an epoch end
    with pytest.raises(
        CheckpointError,
        match=r"last.pt was trained on the sfm poses, not the "
        r"original ones \(--pose-source\)",
    ):
        read_position(path, cfg(), DistInfo(), {"pose_source": "original"})
    assert read_position(path, cfg(), DistInfo(), {"pose_source": "sfm"}) is None


def test_resume_of_a_run_from_before_pose_sets_stays_on_original(tmp_path):
    """Such a last.pt was not checked: the run went on with the manifest's first set (sfm)."""
    path = tmp_path / "last.pt"
    torch.save({"epoch": 8, "train_config": {"epochs": 9}}, path)  # no pose_source anywhere
    with pytest.raises(
        CheckpointError,
        match=r"last.pt was trained on the original poses, not "
        r"the sfm ones \(--pose-source\): continue it with --pose-source original",
    ):
        read_position(path, cfg(), DistInfo(), {"pose_source": "sfm"})
    assert read_position(path, cfg(), DistInfo(), {"pose_source": "original"}) is None


def test_resume_end_to_end_never_switches_an_old_run_to_the_first_set(tmp_path, capsys):
    """final.pt said sfm after 8 of 9 epochs on original: the run went on with the first set."""
    from hgloc.checkpoint import load_checkpoint
    from hgloc.cli.main import main
    from hgloc.synth import synth_scene
    from tests.helpers import train_cli, write_pgt_files

    synth_scene(
        tmp_path / "raw",
        scene="room",
        train_seqs=(1,),
        test_seqs=(3,),
        frames=4,
        seed=0,
        image_size=(48, 64),
        progress=False,
    )
    write_pgt_files(tmp_path / "raw" / "room", tmp_path / "pgt" / "sfm" / "7scenes")
    data = tmp_path / "data"
    assert (
        main(
            [
                "prepare",
                "--root",
                str(tmp_path / "raw"),
                "--out",
                str(data),
                "--workers",
                "0",
                "--image-size",
                "32",
                "--no-progress",
                "--pose-source",
                "sfm,original",
                "--pgt",
                str(tmp_path / "pgt"),
            ]
        )
        == 0
    )
    run = tmp_path / "run"
    args = train_cli(data, "room", run, "--val", "none", "--eval-every", "0")
    assert main([*args, "--epochs", "1", "--pose-source", "original"]) == 0
    last = torch.load(run / "last.pt", weights_only=True)  # as written before pose sets
    del last["train_config"]["pose_source"], last["pose_source"]
    torch.save(last, run / "last.pt")
    capsys.readouterr()
    assert main([*args, "--epochs", "2", "--resume"]) == 1
    assert "trained on the original poses, not the sfm ones" in capsys.readouterr().err
    assert main([*args, "--epochs", "2", "--resume", "--pose-source", "original"]) == 0
    assert load_checkpoint(run / "final.pt")["train_config"]["pose_source"] == "original"
