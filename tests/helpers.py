"""Builders shared by the tests: tiny training configs and checkpoints, temporary files.

torch and hgloc.training.train are imported on demand, so that the file-safety tests
(tests/core/test_atomic.py, tests/data/prepare/test_pipeline.py) stay light.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from hgloc.training.config import TrainConfig

#: The test-only encoder the trainings use (tests/models/tiny_encoder.py, registered by
#: tests/conftest.py): a last.pt of a few hundred KB instead of ResNet34's ~290 MB.
TINY_ENCODER = "tiny-test"

#: A model small enough to train in seconds on CPU: tiny encoder, SPP head, a 64-wide regressor.
SMALL = {"encoder": TINY_ENCODER, "head": "spp", "hidden": 64, "spp_levels": [1, 2]}


def tiny_config(data, scene, out, **overrides) -> TrainConfig:
    """Return a TrainConfig of a 2-epoch CPU run on the tiny scene (32 crops, batch 8)."""
    from hgloc.training.config import TrainConfig

    base = dict(
        data=str(data),
        scene=scene,
        out=str(out),
        model_options=SMALL,
        encoder_weights=None,
        crop_size=(32, 32),
        batch_size=8,
        epochs=2,
        workers=0,
        eval_every=0,
        progress=False,
    )
    return TrainConfig(**{**base, **overrides})


def train_cli(data, scene, out, *extra) -> list[str]:
    """Return ``hgloc train`` arguments for the same tiny run (add ``--epochs`` etc.)."""
    return [
        "train",
        "--data",
        str(data),
        "--scene",
        scene,
        "--out",
        str(out),
        "--encoder",
        TINY_ENCODER,
        "--head",
        "spp",
        "--hidden",
        "64",
        "--spp-levels",
        "1,2",
        "--encoder-weights",
        "none",
        "--crop-size",
        "32",
        "--batch-size",
        "8",
        "--workers",
        "0",
        "--no-progress",
        *extra,
    ]


def tiny_checkpoint(tiny_data, path, tweak=None, *, epoch: int = 1, **extra):
    """Write an untrained tiny model's checkpoint with the tiny scene's stats; return ``path``.

    Crop 32, image size 32. ``tweak(model)`` may change the weights first; ``extra`` goes
    into the checkpoint.
    """
    import torch

    from hgloc.checkpoint import atomic_save, make_checkpoint
    from hgloc.data.prepare.schema import load_manifest
    from hgloc.models import build_model

    data, scene = tiny_data
    manifest = load_manifest(data, scene)
    torch.manual_seed(0)
    model = build_model(
        "hourglasssum-pose",
        weights=None,
        encoder=TINY_ENCODER,
        head="spp",
        hidden=32,
        input_size=(32, 32),
    )
    if tweak is not None:
        tweak(model)
    stats = {"mean": manifest["mean"], "std": manifest["std"]}
    ckpt = make_checkpoint(
        model.eval(),
        stats=stats,
        crop_size=(32, 32),
        scene=scene,
        epoch=epoch,
        image_size=32,
        **extra,
    )
    atomic_save(ckpt, path)
    return path


def temps(folder: Path) -> list[str]:
    """Return the names of the temporary files (``.<name>.tmp-<pid><suffix>``) in ``folder``."""
    return sorted(p.name for p in folder.iterdir() if ".tmp-" in p.name)


def dead_pid() -> int:
    """The pid of a process that has ended (and been reaped)."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


#: The repository root (tests/ sits right under it), for recipes/, docs/ and PYTHONPATH.
REPO = Path(__file__).resolve().parents[1]


class CheckpointWrites:
    """Records ``(file, epoch)`` of every checkpoint written in this process.

    Installed in place of ``hgloc.checkpoint._torch_save`` (by monkeypatch, or by hand).
    """

    def __init__(self):
        import hgloc.checkpoint as checkpoint_module

        self.seen: list[tuple[str, int]] = []
        self.orig = checkpoint_module._torch_save

    def __call__(self, obj, tmp):
        name = Path(tmp).name.split(".tmp-")[0].lstrip(".")
        self.seen.append((name, obj["epoch"]))
        return self.orig(obj, tmp)


def shared_folder(tmp_path_factory, name: str, make) -> Path:
    """Return a folder that ``make(folder)`` fills once per test session, across xdist workers.

    The first worker to ask builds it (under a file lock, in the folder all workers' temporary
    folders share); the others wait for it and reuse it. Tests must only read it.
    """
    import os
    import shutil

    from filelock import FileLock

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent
    folder = root / f"shared-{name}"
    with FileLock(f"{folder}.lock"):
        if not (folder / ".done").exists():
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir(parents=True)
            make(folder)
            (folder / ".done").touch()
    return folder


def write_pgt_files(
    scene_dir,
    out_dir,
    *,
    rgb: bool = False,
    shift=(0.0, 0.0, 0.0),
    drop=(),
    extra=(),
    focal: float = 525.0,
) -> dict:
    """Write ``out_dir/<scene>_{train,test}.txt`` pGT files of a 7-Scenes folder's poses.

    Each frame's ``pose.txt`` (camera-to-world) is written world-to-camera, as the files of
    tsattler/visloc_pseudo_gt_limitations are; ``rgb`` moves it to the colour camera
    (``pose @ inv(COLOR_FROM_DEPTH)``, the D-SLAM files), ``shift`` adds to every camera
    centre, lines are written in reverse (the files have no order). ``drop``: ``(seq,
    frame)`` left out; ``extra``: ``(split, seq, frame)`` lines added. Returns ``{(seq,
    frame): 4x4 camera-to-world written}``.
    """
    import numpy as np
    import torch

    from hgloc.data.readers.pgt import format_pgt_line
    from hgloc.data.readers.sevenscenes.layout import (
        COLOR_FROM_DEPTH,
        SPLIT_FILES,
        parse_pose,
        parse_split,
    )
    from hgloc.geometry import matrix_to_pose

    scene_dir, out_dir = Path(scene_dir), Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = {}
    for split, fname in SPLIT_FILES.items():
        lines = []
        for seq in parse_split((scene_dir / fname).read_text()):
            for pose in sorted((scene_dir / f"seq-{seq:02d}").glob("frame-*.pose.txt")):
                frame = int(pose.name.split(".")[0].split("-")[1])
                T = parse_pose(pose.read_text())
                if rgb:
                    T = T @ np.linalg.inv(np.array(COLOR_FROM_DEPTH))
                T[:3, 3] += np.asarray(shift)
                written[seq, frame] = T
                if (seq, frame) not in drop:
                    q, t = matrix_to_pose(torch.from_numpy(T))
                    lines.append(format_pgt_line(seq, frame, q, t, focal))
        for sp, seq, frame in extra:
            if sp == split:
                lines.append(format_pgt_line(seq, frame, [1, 0, 0, 0], [0, 0, 0], focal))
        name = f"{scene_dir.name}_{split}.txt"
        (out_dir / name).write_text("".join(reversed(lines)))
    return written


#: The model options of the training tests' runs (tests/training, e2e/test_train_eval.py):
#: tiny encoder, SPP head, a 128-wide regressor.
SPP_128 = {"encoder": TINY_ENCODER, "head": "spp", "hidden": 128, "spp_levels": [1, 2]}


def small_config(data, scene, out, **kw) -> TrainConfig:
    """A 2-epoch run of the SPP model on 32x32 crops, seed 1: the training tests' config."""
    from hgloc.training.config import TrainConfig

    base = dict(
        data=str(data),
        scene=scene,
        out=str(out),
        model="hourglasssum-pose",
        model_options=SPP_128,
        encoder_weights=None,
        crop_size=(32, 32),
        batch_size=8,
        epochs=2,
        workers=0,
        eval_every=0,
        progress=False,
        seed=1,
    )
    base.update(kw)
    return TrainConfig(**base)


def metrics_records(run) -> list[dict]:
    """The records of a run's metrics.jsonl."""
    return [json.loads(line) for line in (Path(run) / "metrics.jsonl").read_text().splitlines()]


def protocol_config(data, scene, out, **kw) -> TrainConfig:
    """:func:`tiny_config` validating every epoch (the protocol tests: best.pt, monitoring)."""
    return tiny_config(data, scene, out, **{"eval_every": 1, **kw})


def disk_budget(monkeypatch, nbytes: int) -> None:
    """Make shard writes fail with ENOSPC once ``nbytes`` went to disk (a full disk)."""
    import errno
    import os

    import hgloc.data.prepare.guard as guard

    left = [nbytes]

    def pwrite(fd, data, offset):
        n = len(data)
        if n > left[0]:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        left[0] -= n
        return os.pwrite(fd, data, offset)

    monkeypatch.setattr(guard, "_pwrite", pwrite)


def surface_distance(points):
    """Return each world point's distance ``(P,)`` to the nearest surface of the synthetic room."""
    import numpy as np

    from hgloc.synth import OBJECT_BOXES, ROOM_BOUNDS

    lo, hi = ROOM_BOUNDS
    dist = np.abs(np.minimum(points - lo, hi - points).min(axis=-1))  # to the room's walls
    for box_lo, box_hi in OBJECT_BOXES:
        q = np.maximum(box_lo - points, points - box_hi)  # box signed distance
        sdf = np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(axis=-1), 0)
        dist = np.minimum(dist, np.abs(sdf))
    return dist


def assert_same_weights(a, b) -> None:
    """Assert that two checkpoints hold bit-identical weights (exact resume, seeded runs)."""
    import torch

    from hgloc.checkpoint import load_checkpoint

    wa, wb = load_checkpoint(a)["model"], load_checkpoint(b)["model"]
    assert wa.keys() == wb.keys()
    for k in wa:
        assert torch.equal(wa[k], wb[k]), k


def summary_record(scene="chess", model="hourglasssum-pose", **extra) -> dict:
    """An evaluation summary of fixed numbers, for the table and plot tests."""
    return {
        "scene": scene,
        "model": model,
        "frames": 10,
        "median_translation_m": 0.2,
        "median_rotation_deg": 7.5,
        "mean_translation_m": 0.3,
        "mean_rotation_deg": 9.0,
        "accuracy": {"0.25m_10deg": 0.6},
        "paper": None,
        "checkpoint_epoch": 3,
        "selected_on": "final",
        **extra,
    }


def random_poses(n: int, seed: int = 0):
    """``n`` seeded camera-to-world 4x4 float64 matrices (any rotation, centres within 2 m)."""
    import torch

    from hgloc.geometry import pose_to_matrix

    g = torch.Generator().manual_seed(seed)
    q = torch.nn.functional.normalize(torch.randn(n, 4, generator=g, dtype=torch.float64), dim=-1)
    t = 2 * torch.rand(n, 3, generator=g, dtype=torch.float64) - 1
    return pose_to_matrix(q, t).numpy()


def sevenscenes_pose_folder(scene_dir, poses: dict, train_seqs=(1,)) -> Path:
    """Write a 7-Scenes scene folder of pose files only (no images): ``TrainSplit.txt``,
    ``TestSplit.txt`` (the sequences of ``poses``) and ``seq-XX/frame-XXXXXX.pose.txt`` of
    ``poses``: ``{(seq, frame): 4x4 world_from_cam}``. Returns the folder."""
    from hgloc.data.readers.sevenscenes.layout import format_pose, format_split

    scene_dir = Path(scene_dir)
    scene_dir.mkdir(parents=True)
    (scene_dir / "TrainSplit.txt").write_text(format_split(list(train_seqs)))
    (scene_dir / "TestSplit.txt").write_text(format_split(sorted({s for s, _ in poses})))
    for (seq, frame), T in poses.items():
        (scene_dir / f"seq-{seq:02d}").mkdir(exist_ok=True)
        (scene_dir / f"seq-{seq:02d}" / f"frame-{frame:06d}.pose.txt").write_text(format_pose(T))
    return scene_dir


def twelvescenes_pose_folder(room_dir, poses: list, test_frames: int) -> Path:
    """Write a 12-Scenes room of pose files only: ``info.txt``, ``split.txt`` (the first
    ``test_frames`` frames test) and ``data/frame-XXXXXX.pose.txt`` of ``poses`` (4x4
    world_from_cam, or None: a pose of ``INF`` values). Returns the folder."""
    from hgloc.data.readers.sevenscenes.layout import format_pose
    from hgloc.data.readers.twelvescenes.layout import format_info, format_split

    room_dir = Path(room_dir)
    (room_dir / "data").mkdir(parents=True)
    K = [[585.0, 0, 320], [0, 585.0, 240], [0, 0, 1]]
    (room_dir / "info.txt").write_text(format_info(K, (480, 640)))
    (room_dir / "split.txt").write_text(format_split(test_frames, len(poses)))
    for n, T in enumerate(poses):
        text = format_pose(T) if T is not None else "INF INF INF INF\r\n" * 4
        (room_dir / "data" / f"frame-{n:06d}.pose.txt").write_text(text)
    return room_dir


def dropout_model(dropout: float = 0.5):
    """A small seeded model with a dropout layer (SPP head, hidden 32, 32x32 input), eval mode."""
    import torch

    from hgloc.models import build_model

    torch.manual_seed(0)
    return build_model(
        "hourglasssum-pose",
        weights=None,
        head="spp",
        hidden=32,
        dropout=dropout,
        input_size=(32, 32),
    ).eval()


def constant_pose_checkpoint(data, scene: str, q, t, path, image_size: int):
    """Write a checkpoint whose model outputs the pose ``(q, t)`` whatever the image; return it.

    The tiny model (:data:`SMALL`, 32x32 crops) with its regressor's weights zero and biases
    the pose: the "network" of tests that need a coarse pose near one frame's.
    """
    import torch

    from hgloc.checkpoint import atomic_save, make_checkpoint
    from hgloc.data.prepare.schema import load_manifest
    from hgloc.models import build_model

    torch.manual_seed(0)
    model = build_model("hourglasssum-pose", weights=None, input_size=(32, 32), **SMALL)
    with torch.no_grad():
        for fc, value in ((model.regressor.fc_q, q), (model.regressor.fc_t, t)):
            fc.weight.zero_()
            fc.bias.copy_(torch.as_tensor(value).float())
    manifest = load_manifest(data, scene)
    ckpt = make_checkpoint(
        model.eval(),
        stats={"mean": manifest["mean"], "std": manifest["std"]},
        crop_size=(32, 32),
        scene=scene,
        epoch=1,
        image_size=image_size,
    )
    atomic_save(ckpt, path)
    return path
