"""hgloc.checkpoint: unreadable files, non-finite weights, foreign files, full disk, stale temps."""

from __future__ import annotations

import copy
import errno
import os
import pickle
import subprocess
import sys

import pytest
import torch

import hgloc.checkpoint as checkpoint
from hgloc.checkpoint import (
    DATA_KEYS,
    FORMAT,
    VERSION,
    assert_finite_state,
    atomic_save,
    check_finite_weights,
    data_description,
    data_fingerprint,
    is_torch_checkpoint,
    load_checkpoint,
    make_checkpoint,
    model_from_checkpoint,
)
from hgloc.core.errors import CheckpointError, DiskFullError, HglocError
from tests.helpers import dead_pid, temps

UNREADABLE = "not a readable hgloc checkpoint (corrupt, truncated, or not a checkpoint); hgloc never unpickles arbitrary objects"


class Tiny(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.fc = torch.nn.Linear(3, 2)
        self.bn = torch.nn.BatchNorm1d(2)
        self.config = {"name": "tiny"}


class Custom:  # a class torch.load(weights_only=True) refuses to unpickle
    pass


def ckpt_of(model: torch.nn.Module) -> dict:
    return make_checkpoint(
        model, stats={"mean": [0.5] * 3, "std": [0.2] * 3}, crop_size=(8, 8), scene="s", epoch=1
    )


def _text(p):
    p.write_text("# Notes\n\nThis is not a checkpoint.\n")


def _legacy_pickle(p):
    with open(p, "wb") as f:
        pickle.dump({"a": Custom()}, f, protocol=2)


def _custom_class(p):
    torch.save({"model": Custom()}, p)


def _truncated(p):
    torch.save({"w": torch.randn(1000)}, p)
    p.write_bytes(p.read_bytes()[:1500])


def _zip_not_torch(p):
    import zipfile

    with zipfile.ZipFile(p, "w") as z:
        z.writestr("readme.txt", "hello")


FILES = {
    "text": (_text, "not a torch zip archive"),
    "empty": (lambda p: p.write_bytes(b""), "empty"),
    "legacy_pickle": (_legacy_pickle, "not a torch zip archive"),
    "custom_class": (_custom_class, "Custom"),
    "truncated": (_truncated, "truncated"),
    "zip_not_torch": (_zip_not_torch, "not a torch archive"),
}


def _nan_checkpoint() -> dict:
    ckpt = ckpt_of(Tiny())
    ckpt["model"]["fc.weight"] = torch.full((2, 3), float("nan"))
    return ckpt


class _FullFile:
    """A real file whose writes fail with ENOSPC once ``budget`` bytes went through."""

    def __init__(self, fh, budget: int):
        self.fh, self.budget = fh, budget

    def write(self, data) -> int:
        n = len(memoryview(data).cast("B"))
        if n > self.budget:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.budget -= n
        return self.fh.write(data)

    def __getattr__(self, name):
        return getattr(self.fh, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.fh.close()


@pytest.fixture
def small_fs(tmpfs):
    """A 2 MB tmpfs (skipped where mounting is not permitted)."""
    return tmpfs(2)


@pytest.mark.parametrize("case", sorted(FILES))
def test_unreadable_file_never_suggests_unpickling(case, tmp_path):
    make, why = FILES[case]
    path = tmp_path / "model.pt"
    make(path)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: {UNREADABLE}")
    assert "weights_only" not in msg and "trust" not in msg
    assert why in msg


def test_missing_and_not_hgloc(tmp_path):
    with pytest.raises(CheckpointError, match="checkpoint not found"):
        load_checkpoint(tmp_path / "nope.pt")
    torch.save({"w": torch.ones(1)}, tmp_path / "plain.pt")
    with pytest.raises(CheckpointError, match="not an hgloc checkpoint"):
        load_checkpoint(tmp_path / "plain.pt")


def test_assert_finite_state():
    model = Tiny()
    assert assert_finite_state(model.state_dict()) is True
    with torch.no_grad():
        model.fc.weight[0, 0] = float("nan")
        model.bn.running_var[1] = float("inf")
    with pytest.raises(CheckpointError) as err:
        assert_finite_state(model.state_dict(), "the model")
    msg = str(err.value)
    assert "non-finite weights in 2 of 6 parameters" in msg  # num_batches_tracked is an int
    assert "fc.weight" in msg and "bn.running_var" in msg and "diverged" in msg


def test_make_checkpoint_refuses_non_finite_weights():
    model = Tiny()
    assert ckpt_of(model)["format"] == FORMAT
    with torch.no_grad():
        model.fc.bias.fill_(float("inf"))
    with pytest.raises(CheckpointError, match=r"model tiny has non-finite weights in 1 of 6"):
        ckpt_of(model)


def test_atomic_save_refuses_non_finite_weights(tmp_path):
    with pytest.raises(CheckpointError, match="non-finite weights in 1 of 6 parameters"):
        atomic_save(_nan_checkpoint(), tmp_path / "last.pt")
    assert list(tmp_path.iterdir()) == []


def test_model_from_checkpoint_refuses_non_finite_weights(tmp_path):
    # An old diverged run's file (written before hgloc refused to write such files).
    ckpt = _nan_checkpoint()
    ckpt["model_config"] = {"name": "resnet34-pose", "weights": None}
    path = tmp_path / "best.pt"
    torch.save(ckpt, path)
    loaded = load_checkpoint(path)
    with pytest.raises(CheckpointError) as err:
        model_from_checkpoint(loaded, path)
    assert str(err.value).startswith(
        f"{path}: holds non-finite weights in 1 of 6 parameters (a diverged run?); "
        "use an earlier checkpoint"
    )
    assert "fc.weight" in str(err.value)
    check_finite_weights(ckpt_of(Tiny()), path)  # finite: no error


def test_atomic_save_round_trip_and_replaces_own_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "last.pt"
    atomic_save(ckpt_of(Tiny()), path)
    assert is_torch_checkpoint(path)
    # Replacing checks the file cheaply: its zip directory, never its tensors.
    monkeypatch.setattr(torch, "load", lambda *a, **k: 1 / 0)
    second = ckpt_of(Tiny())
    second["epoch"] = 2
    atomic_save(second, path)
    monkeypatch.undo()
    got = load_checkpoint(path)
    assert got["epoch"] == 2 and got["version"] == VERSION
    torch.testing.assert_close(got["model"]["fc.weight"], second["model"]["fc.weight"])
    assert temps(tmp_path) == []


@pytest.mark.parametrize(
    "content",
    [b"# Results\n\nmy notes\n", b"PK\x03\x04 not really a zip", b""],
    ids=["markdown", "fake_zip", "empty"],
)
def test_atomic_save_refuses_to_replace_a_foreign_file(tmp_path, content):
    path = tmp_path / "best.pt"
    path.write_bytes(content)
    with pytest.raises(HglocError) as err:
        atomic_save(ckpt_of(Tiny()), path)
    assert str(err.value) == (
        f"{path}: exists and is not a torch checkpoint; refusing to replace it "
        "(move it away or choose another path)"
    )
    assert path.read_bytes() == content and temps(tmp_path) == []


def test_atomic_save_removes_stale_temps_of_dead_runs_only(tmp_path):
    dead = dead_pid()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        stale = tmp_path / f".last.pt.tmp-{dead}.pt"  # what kill -9 during a write leaves
        running = tmp_path / f".best.pt.tmp-{live.pid}.pt"
        stale.write_bytes(b"\0" * 10_000)
        running.write_bytes(b"\0" * 10)
        atomic_save(ckpt_of(Tiny()), tmp_path / "last.pt")
        assert not stale.exists() and running.exists()
    finally:
        live.kill()
        live.wait()


def test_atomic_save_full_disk_patched(tmp_path, monkeypatch):
    path = tmp_path / "last.pt"
    atomic_save(ckpt_of(Tiny()), path)
    before = path.read_bytes()
    big = ckpt_of(Tiny())
    big["extra"] = torch.randn(200_000)
    monkeypatch.setattr(
        checkpoint, "open", lambda p, mode: _FullFile(open(p, mode), 100_000), raising=False
    )
    with pytest.raises(DiskFullError) as err:
        atomic_save(big, path)
    assert str(err.value).startswith(f"no space left on device: {path}")
    assert "unexpected pos" not in str(err.value)
    assert path.read_bytes() == before and temps(tmp_path) == []
    monkeypatch.undo()
    assert load_checkpoint(path)["epoch"] == 1


def test_atomic_save_full_disk_tmpfs(small_fs):
    path = small_fs / "last.pt"
    atomic_save(ckpt_of(Tiny()), path)
    before = path.read_bytes()
    big = ckpt_of(Tiny())
    big["extra"] = torch.randn(1_000_000)  # 4 MB on a 2 MB file system
    with pytest.raises(DiskFullError) as err:
        atomic_save(big, path)
    assert str(err.value).startswith(f"no space left on device: {path}")
    assert path.read_bytes() == before and temps(small_fs) == []
    assert load_checkpoint(path)["epoch"] == 1


def test_optimizer_state_takes_the_parameter_layout():
    from hgloc.checkpoint import match_state_layout as _match_state_layout

    p = torch.nn.Parameter(torch.randn(2, 3, 4, 4))
    opt = torch.optim.Adam([p], fused=True)
    p.grad = torch.randn_like(p)
    opt.step()
    state = opt.state[p]
    state["exp_avg"] = state["exp_avg"].contiguous(memory_format=torch.channels_last)
    before = state["exp_avg"].clone()
    _match_state_layout(opt)
    assert opt.state[p]["exp_avg"].stride() == p.stride()
    assert torch.equal(opt.state[p]["exp_avg"], before)


def _manifest() -> dict:
    shard = {"file": "train-00000.h5", "frames": 24, "fingerprint": "abc"}
    return {
        "scene": "chess",
        "dataset": "7scenes",
        "image_size": [256, 341],
        "source_image_size": [480, 640],
        "mean": [0.5, 0.4, 0.3],
        "std": [0.2, 0.2, 0.2],
        "splits": {"train": {"frames": 24, "shards": [shard]}, "test": {"frames": 0, "shards": []}},
        "source": {"path": "/somewhere/7scenes", "layout": "folders"},
    }


def test_data_description_records_what_the_commands_need():
    described = data_description(_manifest())
    assert set(described) == set(DATA_KEYS)
    assert described["source_image_size"] == [480, 640]
    assert described["shard_image_size"] == [256, 341]
    assert (described["units"], described["pose_source"]) == ("m", "original")
    assert described["intrinsics"] is None and described["dataset"] == "7scenes"
    K = {"fx": 585.0, "fy": 585.0, "cx": 320.0, "cy": 240.0}
    other = {
        **_manifest(),
        "pose_sources": ["original", "sfm"],
        "intrinsics": K,
        "units": "model units",
    }
    other.pop("source_image_size")  # a manifest of an older prepare
    described = data_description(other, "sfm")  # the set trained on, not the manifest's first
    assert (described["pose_source"], described["intrinsics"]) == ("sfm", K)
    assert described["units"] == "model units" and described["source_image_size"] is None


def test_data_fingerprint_follows_the_content_not_the_folder():
    base = data_fingerprint(_manifest())
    assert len(base) == 16 and base == data_fingerprint(copy.deepcopy(_manifest()))
    moved = _manifest()
    moved["source"]["path"] = "/elsewhere"
    assert data_fingerprint(moved) == base
    changes = [
        lambda m: m["mean"].__setitem__(0, 0.51),
        lambda m: m["std"].__setitem__(2, 0.21),
        lambda m: m["splits"]["train"].__setitem__("frames", 23),
        lambda m: m["splits"]["train"]["shards"][0].__setitem__("file", "train-00001.h5"),
        lambda m: m["splits"]["train"]["shards"][0].__setitem__("fingerprint", "abd"),
        lambda m: m.__setitem__("scene", "fire"),
    ]
    for change in changes:
        m = _manifest()
        change(m)
        assert data_fingerprint(m) != base


@pytest.mark.parametrize(
    ("ckpt", "source"),
    [
        ({"train_config": {"pose_source": "sfm"}}, "sfm"),
        ({"train_config": {"epochs": 3}, "pose_source": "dslam"}, "dslam"),
        ({"train_config": {"epochs": 3}}, "original"),  # before pose sets: the only set
        ({"train_config": None}, "original"),
        ({}, "original"),
    ],
)
def test_trained_pose_source_of_old_checkpoints_is_original(ckpt, source):
    assert checkpoint.trained_pose_source(ckpt) == source
