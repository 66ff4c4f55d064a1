"""torchrun helpers in a single process (world 1); the multi-process paths are in e2e/test_ddp."""

from __future__ import annotations

import types

import pytest
import torch

from hgloc.training import distributed
from hgloc.training.distributed import DistInfo, agreed, all_reduce_sum, init_distributed, shutdown


def test_defaults_are_a_single_process():
    d = DistInfo()
    assert (d.rank, d.world, d.local_rank) == (0, 1, 0)
    assert d.main


def test_only_rank_zero_is_main():
    assert DistInfo(rank=0, world=4).main
    assert not DistInfo(rank=3, world=4, local_rank=1).main


@pytest.mark.parametrize("world", [None, "1", "0"])
def test_init_without_torchrun_is_a_single_process(monkeypatch, world):
    if world is None:
        monkeypatch.delenv("WORLD_SIZE", raising=False)
    else:
        monkeypatch.setenv("WORLD_SIZE", world)
    monkeypatch.setenv("LOCAL_RANK", "3")  # ignored without a world
    called = []
    monkeypatch.setattr(distributed.dist, "init_process_group", lambda **kw: called.append(kw))
    assert init_distributed("cpu") == DistInfo()
    assert called == []


def test_init_under_torchrun_picks_the_backend(monkeypatch):
    monkeypatch.setenv("WORLD_SIZE", "4")
    monkeypatch.setenv("LOCAL_RANK", "1")
    calls = []
    fake = types.SimpleNamespace(
        is_initialized=lambda: False,
        init_process_group=lambda backend: calls.append(backend),
        get_rank=lambda: 3,
        get_world_size=lambda: 4,
    )
    monkeypatch.setattr(distributed, "dist", fake)
    assert init_distributed("cuda") == DistInfo(3, 4, 1)
    assert init_distributed("cpu") == DistInfo(3, 4, 1)
    assert calls == ["nccl", "gloo"]


def test_shutdown_of_a_single_process_does_nothing(monkeypatch):
    called = []
    monkeypatch.setattr(distributed.dist, "destroy_process_group", lambda: called.append(1))
    shutdown(DistInfo())
    assert called == []


def test_all_reduce_sum_in_one_process_is_the_identity():
    v = torch.tensor([1.0, 2.0])
    assert all_reduce_sum(v, DistInfo()) is v


@pytest.mark.parametrize("requested", [True, False])
def test_agreed_in_one_process_is_the_local_request(requested):
    stop = types.SimpleNamespace(requested=requested)
    assert agreed(stop, DistInfo(), torch.device("cpu")) is requested


def test_average_gradients_divides_by_the_world(monkeypatch):
    reduced = []
    fake = types.SimpleNamespace(
        all_reduce=lambda g: (reduced.append(g.clone()), g.mul_(2)), get_world_size=lambda: 2
    )
    monkeypatch.setattr(distributed, "dist", fake)
    lin = torch.nn.Linear(2, 1)
    lin.weight.grad = torch.tensor([[1.0, 3.0]])
    lin.bias.grad = None  # parameters without a gradient are left alone
    distributed.average_gradients(lin)
    assert len(reduced) == 1
    assert torch.equal(lin.weight.grad, torch.tensor([[1.0, 3.0]]))  # (2 * g) / 2
    assert lin.bias.grad is None
