"""Shared fixtures: device/dtype parametrisation (kornia's habit) and seeded generators."""

from __future__ import annotations

import os
import subprocess

import pytest
import torch

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture(params=DEVICES)
def device(request) -> torch.device:
    return torch.device(request.param)


@pytest.fixture(params=[torch.float32, torch.float64], ids=["float32", "float64"])
def dtype(request) -> torch.dtype:
    return request.param


@pytest.fixture
def generator() -> torch.Generator:
    return torch.Generator().manual_seed(0)


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory):
    """A small synthetic scene, rendered and prepared once per session: ``(data_dir, scene)``.

    48x64 renders stored with smaller side 32: 2 train sequences of 12 frames, 1 test of 8.
    """
    from hgloc.data.prepare.pipeline import prepare
    from hgloc.synth import synth_scene

    root = tmp_path_factory.mktemp("tiny")
    synth_scene(root / "raw", scene="tinyroom", train_seqs=(1, 2), test_seqs=(3,), frames=12,
                seed=0, image_size=(48, 64), progress=False)  # fmt: skip
    prepare(root / "raw", root / "data", workers=0, image_size=32, progress=False)
    return root / "data", "tinyroom"


@pytest.fixture
def tmpfs(tmp_path):
    """Return ``mount(size_mb) -> Path``: a small tmpfs, unmounted after the test.

    Skips the test where mounting is not permitted (the full-disk tests patch the write
    calls as well, so they run everywhere).
    """
    mounts = []

    def mount(size_mb: int):
        mnt = tmp_path / f"small-{len(mounts)}"
        mnt.mkdir()
        try:
            proc = subprocess.run(
                ["mount", "-t", "tmpfs", "-o", f"size={size_mb}m", "tmpfs", str(mnt)],
                capture_output=True,
                text=True,
            )
        except FileNotFoundError:
            pytest.skip("no mount command")
        if proc.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
        mounts.append(mnt)
        return mnt

    yield mount
    for mnt in mounts:
        subprocess.run(["umount", str(mnt)], check=False)
        if os.path.ismount(mnt):
            subprocess.run(["umount", "-l", str(mnt)], check=False)
