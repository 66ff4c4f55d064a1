"""Shared fixtures: device/dtype parametrisation (kornia's habit) and seeded generators.

The suite's trainings use the test-only encoder of tests/models/tiny_encoder.py (through the
builders in tests/helpers.py); it is registered here, and named in ``HGLOC_PLUGINS`` so that
child processes (``hgloc`` subprocesses, torchrun, recipes) register it too.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
import torch

import tests.models.tiny_encoder  # noqa: F401  (registers the tiny-test encoder)

_REPO = Path(__file__).resolve().parents[1]
_PLUGIN = "tests.models.tiny_encoder"


def _children_know_the_tiny_encoder() -> None:
    plugins = [p for p in os.environ.get("HGLOC_PLUGINS", "").split(",") if p]
    if _PLUGIN not in plugins:
        os.environ["HGLOC_PLUGINS"] = ",".join([*plugins, _PLUGIN])
    paths = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    if str(_REPO) not in paths:
        os.environ["PYTHONPATH"] = os.pathsep.join([str(_REPO), *paths])


def pytest_configure(config):
    """Under xdist, split the cores between the workers: one torch thread pool per core, not
    one per worker per core (two workers' oversubscribed pools contend on every step).
    Child processes (torchrun, recipes, hgloc) inherit OMP_NUM_THREADS, HGLOC_PLUGINS and
    PYTHONPATH."""
    _children_know_the_tiny_encoder()
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if os.environ.get("PYTEST_XDIST_WORKER") and workers > 1:
        threads = max(1, (os.cpu_count() or 1) // workers)
        os.environ["OMP_NUM_THREADS"] = str(threads)
        torch.set_num_threads(threads)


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


def _shared_scene(
    tmp_path_factory, name: str, scene: str, frames: int, render: tuple, **prepare_options
):
    """Render ``scene`` and prepare it once per session under ``name``: the shared folder.

    Two training sequences and one test sequence of ``frames`` renders at ``render`` (H, W);
    ``prepare_options`` are PrepareConfig's (``image_size``, ``depth``, ...).
    """
    from hgloc.data.prepare.config import PrepareConfig
    from hgloc.data.prepare.pipeline import prepare
    from hgloc.synth import synth_scene
    from tests.helpers import shared_folder

    def make(root):
        synth_scene(
            root / "raw",
            scene=scene,
            train_seqs=(1, 2),
            test_seqs=(3,),
            frames=frames,
            seed=0,
            image_size=render,
            progress=False,
        )
        options = dict(workers=0, progress=False, **prepare_options)
        prepare(PrepareConfig(root=root / "raw", out=root / "data", **options))

    return shared_folder(tmp_path_factory, name, make)


def _tiny_scene(tmp_path_factory, name: str, **prepare_options):
    """The tiny scene (48x64 renders stored at 32) under ``name``: ``(data, scene)``."""
    root = _shared_scene(
        tmp_path_factory, name, "tinyroom", 12, (48, 64), image_size=32, **prepare_options
    )
    return root / "data", "tinyroom"


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory):
    """A small synthetic scene, rendered and prepared once per session (one for all xdist
    workers), read-only for the tests: ``(data_dir, scene)``; the renders in ``data_dir.parent
    / "raw"``.

    48x64 renders stored with smaller side 32: 2 train sequences of 12 frames, 1 test of 8.
    """
    return _tiny_scene(tmp_path_factory, "tiny")


@pytest.fixture(scope="session")
def tiny_depth_data(tmp_path_factory):
    """:func:`tiny_data`'s scene prepared with its registered depth, once per session.

    Read-only for the tests (copy it to change it): ``(data_dir, scene)``; the novel views'
    and the untrusted depth's tests use it.
    """
    return _tiny_scene(tmp_path_factory, "tiny-depth", depth=True, depth_camera="synth")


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


@pytest.fixture(scope="session")
def straight(tiny_data, tmp_path_factory):
    """An uninterrupted 5-epoch tiny run with --save-every-min large: ``(run, writes)``.

    The reference that the preemption tests (training/test_loop, training/test_signals,
    e2e/test_preemption) resume against; trained once per session (per xdist worker).
    """
    import hgloc.checkpoint as checkpoint_module
    from hgloc.training.train import train
    from tests.helpers import CheckpointWrites, tiny_config

    data, scene = tiny_data
    w = CheckpointWrites()
    checkpoint_module._torch_save = w
    try:
        out = tmp_path_factory.mktemp("straight") / "run"
        run = train(tiny_config(data, scene, out, epochs=5, save_every_min=1e6))
    finally:
        checkpoint_module._torch_save = w.orig
    return run, w.seen


@pytest.fixture(scope="session")
def tiny_run(tiny_data, tmp_path_factory):
    """A 1-epoch run on the tiny scene (tiny encoder, SPP head, hidden 64), read-only: RUN."""
    from hgloc.training.config import TrainConfig
    from hgloc.training.train import train
    from tests.helpers import TINY_ENCODER

    data, scene = tiny_data
    out = tmp_path_factory.mktemp("evalrun") / "run"
    options = {"encoder": TINY_ENCODER, "head": "spp", "hidden": 64}
    return train(
        TrainConfig(
            data=str(data),
            scene=scene,
            out=str(out),
            model_options=options,
            encoder_weights=None,
            crop_size=(32, 32),
            batch_size=8,
            epochs=1,
            workers=0,
            progress=False,
        )
    )


@pytest.fixture(scope="session")
def depth_scene(tmp_path_factory):
    """``(data_dir, scene, raw_dir)``: 120x160 renders stored at that size, with registered depth.

    Two training sequences of 10 frames and one test sequence of 6, built once per session for
    every xdist worker; read-only (tests that write a feature cache copy the data first). The
    scene of the refinement tests (tests/refine, tests/e2e/test_refine.py, hgloc refine's).
    """
    root = _shared_scene(
        tmp_path_factory, "depth", "refroom", 10, (120, 160), image_size=120, depth=True
    )
    return root / "data", "refroom", root / "raw"
