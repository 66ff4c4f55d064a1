"""hgloc.core.devices: --device auto|cpu|cuda."""

from __future__ import annotations

import pytest


def test_resolve_device(monkeypatch):
    import torch

    from hgloc.core.devices import resolve_device
    from hgloc.core.errors import HglocError

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == "cpu" and resolve_device("cpu") == "cpu"
    with pytest.raises(HglocError, match="CUDA is not available"):
        resolve_device("cuda")
    with pytest.raises(HglocError, match="unknown device 'tpu': expected auto, cpu, cuda"):
        resolve_device("tpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == "cuda" and resolve_device("cuda") == "cuda"
