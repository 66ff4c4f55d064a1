"""hgloc.training.signals: a signal before the first step or during set-up keeps the mid-epoch last.pt."""

from __future__ import annotations

import os
import signal

import pytest

from hgloc.training.config import TrainConfig
from hgloc.training.train import train
from tests import helpers
from tests.helpers import tiny_config


def _config(data, scene, out, **kw) -> TrainConfig:
    return tiny_config(data, scene, out, **{"epochs": 5, **kw})


_assert_same_weights = helpers.assert_same_weights


def test_a_signal_before_the_first_step_keeps_the_mid_epoch_last_pt(
    tiny_data, tmp_path, straight, monkeypatch
):
    import hgloc.training.signals as preempt_module
    import hgloc.training.train as train_module
    from hgloc.core.errors import Preempted

    data, scene = tiny_data
    out = tmp_path / "again"
    forward, calls = train_module.TrainAugment.forward, [0]

    def signal_at_step_8(self, x):
        calls[0] += 1
        if calls[0] == 8:  # epoch 3, step 2: a real SIGTERM to this process
            os.kill(os.getpid(), signal.SIGTERM)
        return forward(self, x)

    monkeypatch.setattr(train_module.TrainAugment, "forward", signal_at_step_8)
    with pytest.raises(Preempted, match="at epoch 3, step 2/3"):
        train(_config(data, scene, out))
    monkeypatch.setattr(train_module.TrainAugment, "forward", forward)
    before = (out / "last.pt").read_bytes()
    # A signal while the resumed run is still being set up: nothing new to write.
    enter = preempt_module.StopSignals.__enter__

    def signalled(self):
        enter(self)
        self.signum = signal.SIGTERM
        return self

    monkeypatch.setattr(preempt_module.StopSignals, "__enter__", signalled)
    with pytest.raises(Preempted, match="at epoch 3, step 2/3") as exc:
        train(_config(data, scene, out, resume=True))
    assert exc.value.exit_code == 75
    assert (out / "last.pt").read_bytes() == before
    monkeypatch.setattr(preempt_module.StopSignals, "__enter__", enter)
    train(_config(data, scene, out, resume=True))
    _assert_same_weights(out / "final.pt", straight[0] / "final.pt")
