"""hgloc.data.prepare.guard: a guarded HDF5 file stays consistent after a failed write."""

from __future__ import annotations

import errno
import io
import os

import h5py
import numpy as np
import pytest

import hgloc.data.prepare.guard as G
from tests import helpers

_budget = helpers.disk_budget


@pytest.mark.parametrize("budget", [0, 600, 2_000, 9_000, 30_000])
def test_guarded_file_stays_consistent_after_a_failed_write(tmp_path, monkeypatch, budget):
    """What HDF5 sees through the guard after ENOSPC is a valid file (memory over disk)."""
    _budget(monkeypatch, budget)
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, size=(6, 40, 50, 3), dtype=np.uint8)
    path = tmp_path / "x.h5"
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC)
    guard = G.GuardedFile(fd)
    with h5py.File(guard, "w") as f:  # written to the end, as if nobody checked
        d = f.create_dataset(
            "images", (8, 40, 50, 3), np.uint8, chunks=(1, 40, 50, 3), maxshape=(None, 40, 50, 3)
        )
        for i, img in enumerate(images):
            d[i] = img
        d.resize(6, axis=0)
        f.attrs["fingerprint"] = "x" * 64
    assert guard.error is not None and guard.error.errno == errno.ENOSPC
    guard.seek(0)
    image = guard.read()
    os.close(fd)
    with h5py.File(io.BytesIO(image), "r") as f:
        np.testing.assert_array_equal(f["images"][()], images)
        assert f.attrs["fingerprint"] == "x" * 64
