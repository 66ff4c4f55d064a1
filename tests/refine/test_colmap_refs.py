"""References from a COLMAP model's points3D (no depth), and scenes with neither refused.

The COLMAP scene is the synthetic room written by ``synth_scene(layout="colmap")`` at
180x240, whose model has poses but no points3D (synth writes none): the test triangulates it
as a structure-from-motion run would leave it, kornia SIFT keypoints of each training image
at that size lifted with the room's rendered depth, observed with 0.5 px of noise, in model
units of half a metre (``prepare --scale 0.5``); the shards are 120x160.
"""

from __future__ import annotations

import json
import shutil
import statistics
from pathlib import Path

import numpy as np
import pytest
import torch

from hgloc.core.errors import DataError
from hgloc.data.shards import ShardDataset
from hgloc.geometry import matrix_to_pose, pose_to_matrix, rotation_error_deg, translation_error
from hgloc.views import perturbation

pycolmap = pytest.importorskip("pycolmap")

SIZE = (180, 240)
#: Model units per metre of the test model (prepared with ``--scale 1/UNITS``).
UNITS = 2.0
NEEDS = "refinement needs registered depth .* or a COLMAP model's points3D"


def _triangulate(project: Path) -> None:
    """Rewrite ``project``'s model with points3D seen by its training images (see the doc)."""
    from torchvision.io import read_image

    from hgloc.refine.features import FeatureExtractor
    from hgloc.refine.lifting import lift_keypoints, to_world
    from hgloc.synth.render import INVALID_DEPTH, intrinsics_matrix, render_frames

    model = project / "sparse" / "0"
    src = pycolmap.Reconstruction(str(model))
    test = set((project / "test_images.txt").read_text().split())
    K = intrinsics_matrix(SIZE)  # the renderer's, pixel centres at integers
    rec = pycolmap.Reconstruction()
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    rec.add_camera_with_trivial_rig(
        pycolmap.Camera(
            camera_id=1,
            model="PINHOLE",
            width=SIZE[1],
            height=SIZE[0],
            params=[fx, fy, cx + 0.5, cy + 0.5],
        )
    )  # COLMAP: the corner at 0
    extractor, rng = FeatureExtractor("sift", 400), np.random.default_rng(0)
    for image_id, image in sorted(src.images.items()):
        M = np.asarray(image.cam_from_world().matrix())
        world_from_cam = torch.eye(4, dtype=torch.float64)
        world_from_cam[:3, :3] = torch.from_numpy(M[:, :3].T)
        world_from_cam[:3, 3] = torch.from_numpy(-M[:, :3].T @ M[:, 3])
        world = torch.zeros((0, 3), dtype=torch.float64)
        xy = np.zeros((0, 2))
        if image.name not in test:
            _, depth_mm = render_frames(world_from_cam[None], SIZE, K)
            depth = torch.where(depth_mm[0] == INVALID_DEPTH, 0, depth_mm[0].int()) / 1000.0
            kp = extractor.extract(read_image(str(project / "images" / image.name)))["keypoints"]
            points, valid = lift_keypoints(kp, depth, K)
            world = to_world(points[valid], world_from_cam)
            xy = kp[valid].double().numpy() + 0.5 + rng.normal(0, 0.5, (int(valid.sum()), 2))
        pose = pycolmap.Rigid3d(image.cam_from_world().rotation, M[:, 3] * UNITS)
        points2D = pycolmap.Point2DList([pycolmap.Point2D(p) for p in xy])
        rec.add_image_with_trivial_frame(
            pycolmap.Image(name=image.name, camera_id=1, image_id=image_id, points2D=points2D), pose
        )
        for j, X in enumerate(world.numpy()):
            rec.add_point3D(X * UNITS, pycolmap.Track([pycolmap.TrackElement(image_id, j)]))
    shutil.rmtree(model)
    model.mkdir()
    rec.write_binary(str(model))


@pytest.fixture(scope="module")
def colmap_scene(tmp_path_factory):
    """``(data, scene, project)``: the triangulated COLMAP room prepared at 120x160."""
    from hgloc.cli.main import main
    from hgloc.synth import synth_scene

    root = tmp_path_factory.mktemp("colmap-refs")
    project = synth_scene(
        root / "raw",
        scene="croom",
        layout="colmap",
        train_seqs=(1, 2),
        test_seqs=(3,),
        frames=8,
        seed=0,
        image_size=SIZE,
        progress=False,
    )
    _triangulate(project)
    code = main(
        [
            "prepare",
            "--root",
            str(project),
            "--out",
            str(root / "data"),
            "--format",
            "colmap",
            "--test-list",
            str(project / "test_images.txt"),
            "--scale",
            str(1 / UNITS),
            "--workers",
            "0",
            "--image-size",
            "120",
            "--progress",
            "off",
        ]
    )
    assert code == 0
    return root / "data", "croom", project


@pytest.fixture(scope="module")
def colmap_refs(colmap_scene, tmp_path_factory):
    """The scene's :class:`~hgloc.refine.ReferenceSet`, opened once on a copy of the data."""
    from hgloc.refine import ReferenceSet

    data, scene, _ = colmap_scene
    copy = tmp_path_factory.mktemp("colmap-refs-copy") / "data"
    shutil.copytree(data, copy)
    return ReferenceSet.open(copy, scene, max_keypoints=300, progress="off")


def test_the_model_gives_every_training_frame_3d_points_in_the_labels_frame(colmap_refs):
    refs = colmap_refs
    assert len(refs) == 16 and refs.cache_path.name == "features-colmap-sift-300.h5"
    assert refs.built and refs.image_size == (120, 160)
    counts = refs.keypoint_counts()
    assert counts.min() >= 20, counts
    # K at the shards' size, in hgloc's pixel convention (centres at integers): the
    # renderer's at 180x240 times s = 2/3, u -> (u + 0.5) s - 0.5; read as COLMAP's (the
    # corner at 0), the principal point would be s / 2 px off.
    from hgloc.synth.render import intrinsics_matrix

    K, s = intrinsics_matrix(SIZE), 120 / SIZE[0]
    want = torch.tensor(
        [
            [K[0, 0] * s, 0, (K[0, 2] + 0.5) * s - 0.5],
            [0, K[1, 1] * s, (K[1, 2] + 0.5) * s - 0.5],
            [0, 0, 1],
        ]
    )
    assert torch.allclose(refs.K, want.double(), atol=1e-9)
    # Each point, seen from its frame's colour camera, lands on its keypoint (metres: the scale).
    for i in (0, 13):
        feats, world = refs.features(i)
        cam = torch.linalg.inv(refs.world_from_color[i])
        X = world @ cam[:3, :3].T + cam[:3, 3]
        uv = X[:, :2] / X[:, 2:] * refs.K.diagonal()[:2] + refs.K[:2, 2]
        err = (uv - feats["keypoints"].double()).norm(dim=1)
        assert float(err.median()) < 0.5 and float(err.max()) < 1.5  # the 0.25 px noise
        assert 0.3 < float(X[:, 2].median()) < 6.0  # metres, not model units


def test_coarse_poses_come_back_near_the_truth(colmap_scene, colmap_refs):
    from benchmarks.refine import coarse_poses
    from hgloc.refine import RefineConfig, Refiner

    data, scene, _ = colmap_scene
    test = ShardDataset(data, scene, "test")
    images = torch.stack([test[i]["image"] for i in range(len(test))])
    q, t = (x.double() for x in test.poses())
    ((q0, t0),) = coarse_poses(q, t, 0.2, 8.0, trials=1)  # moved 0.2 m, turned 8 deg
    results = Refiner(colmap_refs, RefineConfig()).refine_many(images, q0, t0)
    t_err = [float(translation_error(r.t, t[i])) for i, r in enumerate(results)]
    r_err = [float(rotation_error_deg(r.q, q[i])) for i, r in enumerate(results)]
    before_t = statistics.median(float(v) for v in translation_error(t0, t))
    before_r = statistics.median(float(v) for v in rotation_error_deg(q0, q))
    assert sum(r.accepted for r in results) >= 0.7 * len(results)
    assert statistics.median(t_err) <= before_t / 5 and statistics.median(r_err) <= before_r / 5


def test_the_cache_is_reused_and_stale_when_the_model_changes(colmap_scene, colmap_refs, tmp_path):
    from hgloc.refine import ReferenceSet

    _, scene, project = colmap_scene
    copy = tmp_path / "data"
    shutil.copytree(colmap_refs.cache_path.parent.parent, copy)  # with the cache it wrote
    manifest = json.loads((copy / scene / "manifest.json").read_text())
    manifest["splits"]["test"]["shards"][0]["fingerprint"] = "0" * 64  # the test split only
    (copy / scene / "manifest.json").write_text(json.dumps(manifest))
    again = ReferenceSet.open(copy, scene, max_keypoints=300, progress="off")
    assert not again.built and again.cache_path == copy / scene / colmap_refs.cache_path.name
    assert np.array_equal(colmap_refs.keypoint_counts(), again.keypoint_counts())
    model = tmp_path / "model"
    shutil.copytree(project / "sparse" / "0", model)
    rec = pycolmap.Reconstruction(str(model))
    rec.delete_point3D(next(iter(rec.point3D_ids())))  # a re-triangulated model: another map
    rec.write_binary(str(model))
    manifest = json.loads((copy / scene / "manifest.json").read_text())
    manifest["source"]["path"] = str(model)
    (copy / scene / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DataError, match="stale"):
        ReferenceSet.open(copy, scene, max_keypoints=300, rebuild=False, progress="off")
    assert ReferenceSet.open(copy, scene, max_keypoints=300, progress="off").built


@pytest.fixture(scope="module", params=["cambridge", "poses"])
def modelless_scene(request, tmp_path_factory):
    """``(data, scene, dataset)``: a Cambridge-layout or pose-list room, prepared at 32 px."""
    from hgloc.cli.main import main
    from hgloc.synth import synth_scene

    layout = request.param
    root = tmp_path_factory.mktemp(f"no-model-{layout}")
    raw = synth_scene(
        root / "raw",
        scene="flat",
        layout=layout,
        train_seqs=(1,),
        test_seqs=(2,),
        frames=3,
        seed=0,
        image_size=(48, 64),
        progress=False,
    )
    extra = ["--test-list", str(raw / "test_images.txt")] if layout == "poses" else []
    code = main(
        [
            "prepare",
            "--root",
            str(raw),
            "--out",
            str(root / "data"),
            "--format",
            layout,
            *extra,
            "--workers",
            "0",
            "--image-size",
            "32",
            "--progress",
            "off",
        ]
    )
    assert code == 0
    return root / "data", "flat", layout


def test_a_scene_without_depth_or_model_is_refused_naming_what_is_missing(modelless_scene):
    from hgloc.inference.refinement import build_refiner

    data, scene, dataset = modelless_scene
    with pytest.raises(DataError, match=rf"manifest\.json: .*dataset '{dataset}'.* {NEEDS}") as e:
        build_refiner(data, scene, pose_source=None, progress="off")
    assert "prepare the scene again with" not in str(e.value)  # no --depth to give it
    assert not list((data / scene).glob("features-*"))


def test_eval_refine_refuses_it_before_any_work(modelless_scene, tmp_path, capsys):
    from hgloc.cli.main import main
    from tests.helpers import tiny_checkpoint

    data, scene, dataset = modelless_scene
    ckpt = tiny_checkpoint((data, scene), tmp_path / "final.pt")
    out = tmp_path / "eval"
    code = main(
        [
            "eval",
            "--checkpoint",
            str(ckpt),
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
    assert code == 1 and f"dataset '{dataset}'" in err and "a COLMAP model's points3D" in err
    assert "Traceback" not in err and not (out.exists() and any(out.iterdir()))


def test_a_colmap_model_without_points3d_is_refused(colmap_scene, tmp_path):
    """synth's own COLMAP model has poses only: what is missing is named, nothing written."""
    from hgloc.data.readers.colmap import write_model
    from hgloc.inference.refinement import build_refiner

    data, scene, project = colmap_scene
    copy = tmp_path / "data"
    shutil.copytree(data, copy)
    rec = pycolmap.Reconstruction(str(project / "sparse" / "0"))
    names = [im.name for _, im in sorted(rec.images.items())]
    mats = [
        np.linalg.inv(np.vstack([im.cam_from_world().matrix(), [0, 0, 0, 1]]))
        for _, im in sorted(rec.images.items())
    ]
    q, t = matrix_to_pose(torch.from_numpy(np.stack(mats)))
    K = np.asarray(rec.cameras[1].calibration_matrix())
    write_model(tmp_path / "bare", names, q.numpy(), t.numpy(), K, SIZE)
    manifest = json.loads((copy / scene / "manifest.json").read_text())
    manifest["source"]["path"] = str(tmp_path / "bare")
    (copy / scene / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DataError, match=rf"bare: the COLMAP model has no points3D .*{NEEDS}"):
        build_refiner(copy, scene, pose_source=None, progress="off")
    manifest["source"]["path"] = str(tmp_path / "gone")
    (copy / scene / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DataError, match=r"gone\) is not there"):
        build_refiner(copy, scene, pose_source=None, progress="off")
    assert not list((copy / scene).glob("features-*"))


def test_a_model_whose_poses_are_not_the_shards_is_refused(colmap_scene, tmp_path):
    from hgloc.refine import ReferenceSet

    data, scene, project = colmap_scene
    copy, model = tmp_path / "data", tmp_path / "model"
    shutil.copytree(data, copy)
    rec = pycolmap.Reconstruction(str(project / "sparse" / "0"))
    image = rec.images[3]
    pose = image.cam_from_world()
    moved = pycolmap.Rigid3d(pose.rotation, np.asarray(pose.translation) + [0.0, 0.0, 0.1])
    rec.frames[image.frame_id].rig_from_world = moved
    model.mkdir()
    rec.write_binary(str(model))
    manifest = json.loads((copy / scene / "manifest.json").read_text())
    manifest["source"]["path"] = str(model)
    (copy / scene / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DataError, match=rf"image '{image.name}' has another pose in the model"):
        ReferenceSet.open(copy, scene, max_keypoints=300, progress="off")


def test_frame_points_take_the_nearest_observation_within_reach_and_skip_depth_edges():
    from hgloc.refine.colmap_refs import frame_points

    K = torch.tensor([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]], dtype=torch.float64)
    obs_uv = torch.tensor([[10.0, 10.0], [30.0, 30.0], [31.0, 30.0]], dtype=torch.float64)
    z = torch.tensor([2.0, 1.0, 3.0], dtype=torch.float64)
    obs_cam = torch.cat([(obs_uv - K[:2, 2]) / 100.0 * z[:, None], z[:, None]], 1)
    kp = torch.tensor([[11.0, 10.0], [10.0, 13.0], [30.5, 30.0], [60.0, 60.0]])
    points, valid = frame_points(kp, obs_uv, obs_cam, K)
    assert valid.tolist() == [True, False, False, False]  # 3 px too far; an edge; none near
    expected = torch.tensor(
        [(11.0 - 50) / 100 * 2, (10.0 - 40) / 100 * 2, 2.0], dtype=torch.float64
    )
    assert torch.allclose(points[0], expected)  # unprojected at the observation's depth
    assert torch.equal(points[~valid], torch.zeros((3, 3), dtype=torch.float64))
    points, valid = frame_points(kp[:0], obs_uv, obs_cam, K)
    assert points.shape == (0, 3) and valid.shape == (0,)


def test_eval_refine_on_the_colmap_scene_refines_the_network_pose(colmap_scene, tmp_path):
    """The estimator's refinement stage on a COLMAP scene: a constant model's pose, 12 cm and
    6 deg from test frame 2's, is refined there (eval --refine through the CLI)."""
    from hgloc.cli.main import main
    from tests.helpers import constant_pose_checkpoint

    data, scene, _ = colmap_scene
    copy = tmp_path / "data"
    shutil.copytree(data, copy)
    test = ShardDataset(copy, scene, "test")
    q, t = (x.double() for x in test.poses())
    P = perturbation(torch.tensor([[0.12, 0.0, 0.0]]), torch.tensor([[0.0, 0.0, torch.pi / 30]]))
    qk, tk = matrix_to_pose(pose_to_matrix(q[2], t[2]) @ P[0].double())
    constant_pose_checkpoint(copy, scene, qk, tk, tmp_path / "final.pt", image_size=120)
    out = tmp_path / "eval"
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(tmp_path / "final.pt"),
                "--data",
                str(copy),
                "--out",
                str(out),
                "--refine",
                "--progress",
                "off",
            ]
        )
        == 0
    )
    block = json.loads((out / "summary.json").read_text())["refinement"]
    assert block["queries"] == len(test) and block["accepted"] >= 1
    errors = (out / "errors.csv").read_text().splitlines()
    header = errors[0].split(",")
    row = dict(zip(header, errors[1 + 2].split(",")))  # test frame 2
    assert row["refinement"] == "accepted"
    assert (
        float(row["translation_error_m"]) < 0.02 < 0.1 < float(row["network_translation_error_m"])
    )


def test_without_pycolmap_the_model_is_not_read_and_the_extra_is_named(tmp_path, monkeypatch):
    import sys

    from hgloc.core.errors import HglocError
    from hgloc.refine.colmap_refs import load_model

    monkeypatch.setitem(sys.modules, "pycolmap", None)  # import pycolmap raises ImportError
    with pytest.raises(
        HglocError, match=r"points3D .*pycolmap, which is not installed.*hgloc\[colmap\]"
    ):
        load_model(tmp_path)
