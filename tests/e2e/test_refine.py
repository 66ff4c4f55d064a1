"""Refinement end to end: eval --refine, localize --refine and hgloc refine through the one estimator.

The scene is the session's RGB-D room (``depth_scene``: 120x160, registered depth). The
"network" of the entry-point tests is a tiny model whose regressor is set to output one pose
(weights zero, biases the pose): test frame ``K``'s true pose moved by 12 cm and 6 degrees,
so refinement accepts that frame and what the three entry points do with it can be compared.
"""

from __future__ import annotations

import json
import math
import shutil

import h5py
import numpy as np
import pytest
import torch

from hgloc.cli.main import main
from hgloc.data.prepare.schema import POSE_SETS
from hgloc.data.readers.posefile import read_poses
from hgloc.data.shards import ShardDataset
from hgloc.evaluation.outputs import frame_name
from hgloc.geometry import matrix_to_pose, pose_to_matrix, rotation_error_deg
from tests.helpers import constant_pose_checkpoint

#: The test frame the constant model is made to predict near.
K = 2


def _moved(q, t, metres: float, degrees: float, seed: int):
    """``(q, t)`` moved by ``metres`` along a random axis and rotated ``degrees`` about another."""
    import kornia

    g = torch.Generator().manual_seed(seed)
    d = torch.randn(3, generator=g, dtype=torch.float64)
    ax = torch.randn(3, generator=g, dtype=torch.float64)
    R = kornia.geometry.conversions.axis_angle_to_rotation_matrix(
        (ax / ax.norm() * math.radians(degrees))[None]
    )[0]
    T = pose_to_matrix(torch.as_tensor(q).double(), torch.as_tensor(t).double())
    T2 = T.clone()
    T2[:3, :3] = T[:3, :3] @ R
    T2[:3, 3] += d / d.norm() * metres
    return matrix_to_pose(T2)


@pytest.fixture(scope="module")
def constant_checkpoint(depth_scene, tmp_path_factory):
    """A checkpoint whose model outputs one pose near test frame K's, whatever the image."""
    data, scene, _ = depth_scene
    ds = ShardDataset(data, scene, "test")
    q, t = ds.poses()
    qk, tk = _moved(q[K], t[K], 0.12, 6.0, seed=1)
    path = tmp_path_factory.mktemp("constant") / "final.pt"
    return constant_pose_checkpoint(data, scene, qk, tk, path, image_size=min(ds.image_size))


@pytest.fixture(scope="module")
def refined_eval(depth_scene, constant_checkpoint, tmp_path_factory):
    """``hgloc eval --refine`` of the constant model on its own copy of the data: (data, out)."""
    data, scene, _ = depth_scene
    copy = tmp_path_factory.mktemp("refined-eval") / "data"
    shutil.copytree(data, copy)
    out = copy.parent / "eval"
    code = main(
        [
            "eval",
            "--checkpoint",
            str(constant_checkpoint),
            "--data",
            str(copy),
            "--out",
            str(out),
            "--refine",
            "--progress",
            "off",
        ]
    )
    assert code == 0
    return copy, out


def _estimates(path) -> dict[str, tuple]:
    names, q, t = read_poses(path, "world_to_cam")
    return {n: (q[i], t[i]) for i, n in enumerate(names)}


def test_eval_refine_writes_both_results(refined_eval):
    _, out = refined_eval
    summary = json.loads((out / "summary.json").read_text())
    block = summary["refinement"]
    assert block["queries"] == summary["frames"]
    assert block["accepted"] >= 1 and block["reasons"]["accepted"] == block["accepted"]
    assert sum(block["reasons"].values()) == block["queries"]
    assert block["network"]["median_translation_m"] > 0
    assert "refined" in summary["pose_estimate"]
    header = (out / "errors.csv").read_text().splitlines()[0].split(",")
    assert "network_translation_error_m" in header and "refinement" in header
    refined, network = _estimates(out / "estimates.txt"), _estimates(out / "estimates_network.txt")
    assert refined.keys() == network.keys()
    name = frame_name(3, K)
    moved = rotation_error_deg(refined[name][0], network[name][0])
    assert float(moved) > 1.0  # frame K was refined: it moved from the network's pose


def test_every_entry_point_refines_through_the_one_estimator(
    depth_scene,
    refined_eval,
    constant_checkpoint,
    tmp_path,
    capsys,
):
    """Frame K's refined pose is the same from eval, localize and hgloc refine."""
    _, scene, raw = depth_scene
    data, out = refined_eval
    from_eval = _estimates(out / "estimates.txt")
    # hgloc refine of the network's estimates: every frame as eval refined it.
    refined = tmp_path / "refined.txt"
    assert (
        main(
            [
                "refine",
                str(out / "estimates_network.txt"),
                "--data",
                str(data),
                "--images",
                str(raw / scene),
                "--output",
                str(refined),
                "--progress",
                "off",
            ]
        )
        == 0
    )
    from_refine = _estimates(refined)
    assert from_refine.keys() == from_eval.keys()
    for name, (q, t) in from_eval.items():
        assert torch.allclose(from_refine[name][1], t, atol=2e-6), name
        assert float(rotation_error_deg(from_refine[name][0], q)) < 1e-3, name
    # hgloc localize --refine on frame K's image file: the same pose.
    image = raw / scene / frame_name(3, K)
    capsys.readouterr()
    assert (
        main(
            [
                "localize",
                "--checkpoint",
                str(constant_checkpoint),
                str(image),
                "--refine",
                "--data",
                str(data),
                "--progress",
                "off",
            ]
        )
        == 0
    )
    rec = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rec["refined"]["accepted"] is True and rec["refined"]["inliers"] > 0
    q_eval, t_eval = from_eval[frame_name(3, K)]
    assert torch.allclose(torch.tensor(rec["t"]).double(), t_eval.double(), atol=2e-6)
    assert float(rotation_error_deg(torch.tensor(rec["q"]), q_eval)) < 1e-3


def test_test_poses_never_reach_the_references(refined_eval, constant_checkpoint, tmp_path):
    """Rewriting every test pose at random changes nothing refinement chooses."""
    data, out = refined_eval
    copy = tmp_path / "data"
    shutil.copytree(data, copy)
    scene = next(p.name for p in copy.iterdir() if (p / "manifest.json").is_file())
    rng = np.random.default_rng(0)
    for shard in sorted((copy / scene).glob("test-*.h5")):
        with h5py.File(shard, "r+") as f:
            sets = [f"{POSE_SETS}/{s}/{k}" for s in f.get(POSE_SETS, {}) for k in ("q", "t")]
            for key in [k for k in ("q", "t") if k in f] + sets:
                shape = f[key].shape
                v = rng.normal(size=shape).astype(np.float32)
                if shape[-1] == 4:
                    v /= np.linalg.norm(v, axis=-1, keepdims=True)
                f[key][...] = v
    again = tmp_path / "eval"
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(constant_checkpoint),
                "--data",
                str(copy),
                "--out",
                str(again),
                "--refine",
                "--progress",
                "off",
            ]
        )
        == 0
    )
    assert (again / "estimates.txt").read_bytes() == (out / "estimates.txt").read_bytes()
    first = json.loads((out / "summary.json").read_text())["refinement"]
    second = json.loads((again / "summary.json").read_text())["refinement"]
    assert first["reasons"] == second["reasons"]


def test_refine_brings_any_method_s_estimates_to_centimetres(depth_scene, refined_eval, tmp_path):
    """hgloc refine on the truth moved by 20 cm / 8 degrees: medians at least 5x smaller."""
    _, scene, raw = depth_scene
    data, _ = refined_eval
    ds = ShardDataset(data, scene, "test")
    q, t = ds.poses()
    seq, frame = ds.frame_ids()
    names = [frame_name(int(s), int(f)) for s, f in zip(seq, frame)]
    from hgloc.data.readers.posefile import write_poses

    moved = [_moved(q[i], t[i], 0.20, 8.0, seed=10 + i) for i in range(len(names))]
    coarse = tmp_path / "coarse.txt"
    write_poses(
        coarse,
        [{"image": n, "q": m[0].tolist(), "t": m[1].tolist()} for n, m in zip(names, moved)],
        "world_to_cam",
    )
    out = tmp_path / "refined.txt"
    assert (
        main(
            [
                "refine",
                str(coarse),
                "--data",
                str(data),
                "--scene",
                scene,
                "--images",
                str(raw / scene),
                "--output",
                str(out),
                "--device",
                "cpu",  # the features' device (PnP is pycolmap's, on the CPU)
                "--progress",
                "off",
            ]
        )
        == 0
    )
    got = _estimates(out)
    t_err = [float((got[n][1] - t[i].double()).norm()) for i, n in enumerate(names)]
    r_err = [float(rotation_error_deg(got[n][0], q[i])) for i, n in enumerate(names)]
    assert np.median(t_err) <= 0.20 / 5 and np.median(r_err) <= 8.0 / 5, (t_err, r_err)


def test_refinement_needs_depth_and_says_so(tiny_data, tiny_run, tmp_path, capsys):
    """Shards without depth: a named error before any work, no output written."""
    data, scene = tiny_data
    out = tmp_path / "eval"
    code = main(
        [
            "eval",
            "--checkpoint",
            str(tiny_run / "final.pt"),
            "--data",
            str(data),
            "--out",
            str(out),
            "--refine",
            "--progress",
            "off",
        ]
    )
    err = capsys.readouterr().err
    assert code == 1 and "depth" in err and "Traceback" not in err
    assert not (out / "summary.json").exists()


def test_localize_refine_refuses_another_scene_and_another_size(
    depth_scene,
    refined_eval,
    constant_checkpoint,
    tmp_path,
    capsys,
):
    _, scene, raw = depth_scene
    data, _ = refined_eval
    image = raw / scene / frame_name(3, 0)
    code = main(
        [
            "localize",
            "--checkpoint",
            str(constant_checkpoint),
            str(image),
            "--refine",
            "--data",
            str(data),
            "--scene",
            "elsewhere",
            "--progress",
            "off",
        ]
    )
    assert code == 1 and "trained on" in capsys.readouterr().err
    from PIL import Image

    wide = tmp_path / "wide.png"
    Image.open(image).resize((240, 120)).save(wide)
    code = main(
        [
            "localize",
            "--checkpoint",
            str(constant_checkpoint),
            str(wide),
            "--refine",
            "--data",
            str(data),
            "--progress",
            "off",
        ]
    )
    err = capsys.readouterr().err
    assert code == 1 and "reference frames" in err and "160x120" in err
    assert (
        main(["localize", "--checkpoint", str(constant_checkpoint), str(image), "--refine"]) == 2
    )  # --refine without --data: a usage error
