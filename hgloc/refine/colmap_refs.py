"""Reference features of a scene prepared from a COLMAP model: its points3D give the 2D-3D.

A scene prepared with ``hgloc prepare --format colmap`` has no depth, but the model it came
from (the manifest's ``source.path``) has, for each registered image, observations
(``Image.points2D``) whose ``point3D_id`` names a triangulated world point: the hloc way of
refining against a structure-from-motion map. :func:`colmap_arrays` turns them into the
packed arrays of :mod:`hgloc.refine.cache` (the same layout
:func:`hgloc.refine.build.open_arrays` makes from depth), so retrieval, matching and the
:class:`~hgloc.refine.refiner.Refiner` are unchanged:

1. each training frame of the shards is found in the model by the name prepare recorded
   (``splits.train.names``); the model's poses, times one scale fitted to the shards' camera
   centres (``--scale``), must be the shards' (otherwise the model changed since prepare);
2. the query's own features (:class:`~hgloc.refine.features.FeatureExtractor`: kornia's
   scale-space SIFT, orientation and scale of its own) are detected on the shard image, so a
   reference descriptor is what a query descriptor of the same place would be; kornia's
   patch descriptor at a fixed scale, computed at the observations, would not match the
   query's scale-space descriptors;
3. a keypoint within :data:`RADIUS_PX` (shard pixels) of an observation takes that
   observation's 3D point, moved across the viewing ray by the keypoint's offset at the
   point's depth (``X + z K^-1 [du, dv, 0]``, as lifting a depth map at the keypoint would);
   one with two observations of unlike depth (spread over
   :data:`~hgloc.refine.lifting.EDGE_TOLERANCE`) within reach is dropped, as on a depth edge.

Conventions: COLMAP's pixel coordinates put the image's corner at ``(0, 0)`` (the first
pixel's centre at ``(0.5, 0.5)``); hgloc's put pixel centres at integers, so a COLMAP
``x`` at the model camera's width ``W`` is ``x * w / W - 0.5`` at the shard's ``w`` (the
principal point likewise). Only the camera's focal lengths and principal point are used
(the shards are the images as stored, the query's PnP is pinhole): distortion is ignored.
World points are in the model's frame times the scale, the labels' frame (COLMAP labels'
``label_from_color`` is the identity). The cache is ``features-colmap-<kind>-<max>.h5``,
tied to the training split's fingerprint (:func:`~hgloc.refine.build.train_fingerprint`)
and to a hash of the model's ``images``/``points3D`` files.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch
from kornia.geometry.linalg import inverse_transformation, transform_points

from hgloc.core.errors import DataError
from hgloc.core.progress import progress
from hgloc.data.prepare.depth import scale_intrinsics
from hgloc.data.prepare.schema import MANIFEST_NAME, load_manifest
from hgloc.data.readers.colmap import require_pycolmap
from hgloc.data.readers.formats import find_format
from hgloc.data.shards import ShardDataset
from hgloc.geometry import matrix_to_pose, pose_to_matrix, rotation_error_deg
from hgloc.refine.build import NEEDS, pack, train_fingerprint
from hgloc.refine.cache import cache_path, read_cache, write_cache
from hgloc.refine.features import FeatureExtractor
from hgloc.refine.lifting import EDGE_TOLERANCE

__all__ = [
    "RADIUS_PX",
    "colmap_arrays",
    "frame_points",
    "image_table",
    "is_colmap_scene",
    "load_model",
    "observations",
]

#: Farthest an observation may be from a keypoint (shard pixels) to give it its 3D point.
RADIUS_PX = 1.5
#: The model's poses and the shards' must agree to this (degrees; metres per metre of extent).
_POSE_DEG, _POSE_REL = 0.05, 1e-3


def is_colmap_scene(manifest: dict) -> bool:
    """Whether a manifest is a COLMAP scene without registered depth (refined from its model).

    Args:
        manifest: the prepared scene's parsed manifest (its ``dataset`` and ``depth``).
    """
    block = manifest.get("depth")
    depth = isinstance(block, dict) and block.get("registered") is True
    fmt = find_format(manifest.get("dataset"))
    return fmt is not None and fmt.points3d and not depth  # a model with points3D


def _model_folder(manifest: dict, where: str) -> Path:
    source = manifest.get("source")
    path = source.get("path") if isinstance(source, dict) else None
    if not isinstance(path, str) or not Path(path).is_dir():
        raise DataError(
            f"{where}: the COLMAP model the scene was prepared from ({path}) is not there; "
            "refinement of a scene without depth needs its model's points3D"
        )
    return Path(path)


def load_model(model: Path):
    """Return the ``pycolmap.Reconstruction`` of a model folder that has points3D.

    Args:
        model: the COLMAP model folder (``cameras``, ``images``, ``points3D`` files).

    Raises:
        HglocError: pycolmap is not installed (the message names the extra).
        DataError: not a readable model, or a model without any 3D point.
    """
    pycolmap = require_pycolmap("refinement against a COLMAP model's points3D")
    try:
        rec = pycolmap.Reconstruction(str(model))
    except Exception as err:  # pycolmap raises RuntimeError/ValueError for broken models
        raise DataError(f"{model}: not a readable COLMAP model ({err})") from None
    if rec.num_points3D() == 0:
        raise DataError(
            f"{model}: the COLMAP model has no points3D (no triangulated point) and the scene "
            f"no depth; {NEEDS} (triangulate the model: colmap point_triangulator)"
        )
    return rec


def image_table(rec) -> dict[str, dict]:
    """Return ``{image name: {"id", "R" (3, 3), "t" (3,), "camera"}}`` of the registered images.

    ``R``, ``t`` are the image's cam_from_world (``x_cam = R x_world + t``, model units);
    ``camera`` is ``(W, H, fx, fy, cx, cy)`` in COLMAP's pixel convention.

    Args:
        rec: a ``pycolmap.Reconstruction`` (:func:`load_model`); images without a pose are
            left out.
    """
    out = {}
    for image in rec.images.values():
        has_pose = image.has_pose() if callable(image.has_pose) else image.has_pose
        if not has_pose:
            continue
        pose = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
        M = np.asarray(pose.matrix(), np.float64)
        cam = rec.cameras[image.camera_id]
        K = np.asarray(cam.calibration_matrix(), np.float64)
        out[image.name] = {
            "id": image.image_id,
            "R": M[:, :3],
            "t": M[:, 3],
            "camera": (int(cam.width), int(cam.height), K[0, 0], K[1, 1], K[0, 2], K[1, 2]),
        }
    return out


def observations(rec, image_id: int) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(xy (N, 2), xyz (N, 3))`` float64: an image's observations that have a 3D point.

    ``xy`` in COLMAP pixels (the image corner at 0), ``xyz`` in the model's frame and units.

    Args:
        rec: a ``pycolmap.Reconstruction``.
        image_id: the model's id of the image (:func:`image_table`'s ``"id"``).
    """
    image = rec.images[image_id]
    seen = [(p.xy, rec.point3D(p.point3D_id).xyz) for p in image.points2D if p.has_point3D()]
    return (
        np.array([a for a, _ in seen], np.float64).reshape(-1, 2),
        np.array([b for _, b in seen], np.float64).reshape(-1, 3),
    )


def _model_hash(model: Path) -> str:
    """A hash of the model's images and points3D files (a re-triangulated model is another)."""
    h = hashlib.sha256()
    for name in ("images.bin", "images.txt", "points3D.bin", "points3D.txt"):
        if (model / name).is_file():
            h.update(name.encode() + (model / name).read_bytes())
    return h.hexdigest()[:16]


def _training_split(data_root, scene: str, manifest: dict, pose_source) -> ShardDataset:
    where = f"{data_root}/{scene}/{MANIFEST_NAME}"
    train = manifest.get("splits", {}).get("train")
    if not isinstance(train, dict):
        raise DataError(f"{where}: no train split, so no reference frames to refine against")
    ds = ShardDataset(data_root, scene, "train", pose_source=pose_source)
    if len(ds) == 0:
        raise DataError(f"{where}: the train split has no frames, so nothing to refine against")
    names = train.get("names")
    if not isinstance(names, list) or len(names) != len(ds):
        raise DataError(
            f"{where}: splits.train.names does not list the {len(ds)} training frames, so they "
            "cannot be found in the COLMAP model: prepare the scene again"
        )
    return ds


def _matched(ds: ShardDataset, obs: dict, model: Path) -> tuple[list[dict], float]:
    """The model's images (:func:`image_table` rows) of the training frames, and the scale.

    The rows are in shard order. The scale (metres per model unit, ``prepare --scale``; 1
    without it) is fitted to the camera centres; rotations and scaled centres must then be
    the shards'.
    """
    names = ds.manifest["splits"]["train"]["names"]
    missing = [n for n in names if n not in obs]
    if missing:
        raise DataError(
            f"{model}: {len(missing)} training image(s) of the prepared scene are not registered "
            f"in the model (first: {missing[0]!r}); the model changed since prepare: prepare again"
        )
    frames = [obs[n] for n in names]
    R = torch.from_numpy(np.stack([f["R"] for f in frames]))
    c_model = -(R.transpose(1, 2) @ torch.from_numpy(np.stack([f["t"] for f in frames]))[..., None])
    c_model = c_model[..., 0]
    q, t = (x.double() for x in ds.poses())
    denom = float((c_model * c_model).sum())
    scale = float((t * c_model).sum()) / denom if denom > 1e-12 else 1.0
    world_from_cam = torch.eye(4, dtype=torch.float64).repeat(len(R), 1, 1)
    world_from_cam[:, :3, :3], world_from_cam[:, :3, 3] = R.transpose(1, 2), c_model
    q_model, _ = matrix_to_pose(world_from_cam)
    off_deg = rotation_error_deg(q_model, q)
    off_m = (c_model * scale - t).norm(dim=1)
    extent = max(float(t.norm(dim=1).max()), 1.0)
    worst = torch.maximum(off_deg / _POSE_DEG, off_m / (_POSE_REL * extent))
    if bool((worst > 1).any()) or scale <= 0:
        i = int(worst.argmax())  # the image that moved, not one the scale fit pulled along
        raise DataError(
            f"{model}: image {names[i]!r} has another pose in the model than in the prepared "
            f"shards ({float(off_deg[i]):.3g} deg, {float(off_m[i]):.3g} m apart at scale "
            f"{scale:.6g}); the model changed since prepare: prepare again"
        )
    return frames, scale


def _camera(frames: list[dict], manifest: dict, model: Path, image_size) -> torch.Tensor:
    """``(3, 3)`` float64 hgloc intrinsics at the shards' size of the training images' camera."""
    cameras = {tuple(round(float(v), 6) for v in f["camera"]) for f in frames}
    if len(cameras) != 1:
        raise DataError(
            f"{model}: the training images use {len(cameras)} cameras of different sizes or "
            "intrinsics; refinement uses one camera for references and queries"
        )
    W, H, fx, fy, cx, cy = cameras.pop()
    source = manifest.get("source_image_size")
    if source is not None and [int(H), int(W)] != [int(v) for v in source]:
        raise DataError(
            f"{model}: the camera is {int(W)}x{int(H)}, the prepared images were "
            f"{int(source[1])}x{int(source[0])}: the model is not of these images"
        )
    k = scale_intrinsics({"fx": fx, "fy": fy, "cx": cx - 0.5, "cy": cy - 0.5}, (H, W), image_size)
    return torch.tensor(
        [[k["fx"], 0.0, k["cx"]], [0.0, k["fy"], k["cy"]], [0.0, 0.0, 1.0]], dtype=torch.float64
    )


def frame_points(
    keypoints, obs_uv, obs_cam, K, radius: float = RADIUS_PX, edge: float = EDGE_TOLERANCE
) -> tuple[torch.Tensor, torch.Tensor]:
    """Return the colour-camera 3D points of keypoints near observations, and which are valid.

    Args:
        keypoints: ``(M, 2)`` ``(u, v)`` pixels (hgloc's convention) of one frame.
        obs_uv: ``(N, 2)`` its observations' pixels, same convention and size.
        obs_cam: ``(N, 3)`` their 3D points in the frame's camera (``z > 0``).
        K: ``(3, 3)`` the frame's intrinsics.
        radius: farthest an observation may be from a keypoint to give it its point,
            pixels (:data:`RADIUS_PX`).
        edge: the largest relative depth spread of the two nearest observations within
            ``radius``; a keypoint with a larger one is dropped (as on a depth edge).

    Returns:
        ``(points (M, 3) float64, valid (M,) bool)``: a valid keypoint's point is its nearest
        observation's, moved by the keypoint's pixel offset at that depth; invalid rows zeros.
    """
    kp = keypoints.to(torch.float64)
    M, N = len(kp), len(obs_uv)
    points = torch.zeros((M, 3), dtype=torch.float64)
    if M == 0 or N == 0:
        return points, torch.zeros(M, dtype=torch.bool)
    d, j = torch.cdist(kp, obs_uv.to(torch.float64)).topk(min(2, N), dim=1, largest=False)
    z = obs_cam[:, 2].to(torch.float64)
    valid = d[:, 0] <= radius
    if N >= 2:
        z1, z2 = z[j[:, 0]], z[j[:, 1]]
        valid &= ~((d[:, 1] <= radius) & ((z1 - z2).abs() > edge * torch.minimum(z1, z2)))
    near = j[:, 0]
    du = kp - obs_uv.to(torch.float64)[near]
    shift = torch.stack([du[:, 0] / K[0, 0], du[:, 1] / K[1, 1], torch.zeros(M, dtype=du.dtype)], 1)
    moved = obs_cam.to(torch.float64)[near] + z[near, None] * shift
    return torch.where(valid[:, None], moved, 0.0), valid


def _frame_arrays(
    extractor: FeatureExtractor,
    image,
    obs,
    world_from_cam,
    scale: float,
    K: torch.Tensor,
    source_size,
    edge: float,
):
    """One training frame's ``(keypoints, descriptors float16, points float32)`` (cache rows).

    ``obs`` is :func:`observations`' ``(xy, xyz)`` of the frame's model image.
    """
    f = extractor.extract(image)
    h, w = image.shape[-2:]
    H, W = source_size
    world = torch.from_numpy(obs[1]) * scale
    cam = transform_points(inverse_transformation(world_from_cam[None]), world[None])[0]
    front = cam[:, 2] > 0
    xy = torch.from_numpy(obs[0])[front]
    uv = xy * torch.tensor([w / W, h / H], dtype=torch.float64) - 0.5  # COLMAP -> hgloc pixels
    points, valid = frame_points(f["keypoints"], uv, cam[front], K, edge=edge)
    return (
        f["keypoints"][valid].numpy(),
        f["descriptors"][valid].numpy().astype(np.float16),
        points[valid].numpy().astype(np.float32),
    )


def _compute(ds, rec, frames, scale, K, source_size, extractor, edge, mode) -> dict:
    q, t = (x.double() for x in ds.poses())
    world_from_cam = pose_to_matrix(q, t)
    rows = []
    for i in progress(
        range(len(ds)), mode=mode, desc=f"{ds.scene} reference features (COLMAP)", unit="frame"
    ):
        obs = observations(rec, frames[i]["id"])
        rows.append(
            _frame_arrays(
                extractor, ds[i]["image"], obs, world_from_cam[i], scale, K, source_size, edge
            )
        )
    D = max((fr[1].shape[1] for fr in rows if len(fr[1])), default=128)
    seq, frame = ds.frame_ids()
    return pack(rows, seq, frame, D)


def colmap_arrays(
    data_root,
    scene: str,
    extractor: FeatureExtractor,
    pose_source,
    edge: float,
    rebuild: bool,
    mode,
):
    """Return ``(training split, arrays, cache path, computed now, camera)`` of a COLMAP scene.

    ``camera`` is ``{"K": (3, 3) float64 at the shards' size, "label_from_color": (4, 4)
    identity}``; the arrays are :mod:`hgloc.refine.cache`'s layout (see the module doc).

    Args:
        data_root: the ``hgloc prepare`` output folder.
        scene: the scene, prepared with ``--format colmap``; its model is the manifest's
            ``source.path``.
        extractor: the feature extractor (its kind and ``max_keypoints`` name the cache).
        pose_source: the pose set of the split's labels; None: the manifest's first.
        edge: the largest relative depth spread of nearby observations (:func:`frame_points`).
        rebuild: recompute and replace a stale cache; False raises for one.
        mode: the ``--progress`` mode of the feature pass.

    Raises:
        HglocError: pycolmap is not installed.
        DataError: no train split or frames, the model gone, unreadable, without points3D, of
            other images or poses than the shards, with several cameras; a cache of another
            scene, or stale with ``rebuild=False``.
    """
    manifest = load_manifest(data_root, scene)
    where = f"{data_root}/{scene}/{MANIFEST_NAME}"
    model = _model_folder(manifest, where)
    ds = _training_split(data_root, scene, manifest, pose_source)
    rec = load_model(model)
    frames, scale = _matched(ds, image_table(rec), model)
    K = _camera(frames, manifest, model, ds.image_size)
    source_size = tuple(int(v) for v in frames[0]["camera"][1::-1])
    camera = {"K": K, "label_from_color": torch.eye(4, dtype=torch.float64)}
    path = cache_path(data_root, scene, f"colmap-{extractor.kind}", extractor.max_keypoints)
    fingerprint = train_fingerprint(ds.manifest)  # a rewritten test split keeps it
    settings = {
        "features": extractor.kind,
        "detector": extractor.detector,
        "max_keypoints": extractor.max_keypoints,
        "edge": float(edge),
        "radius": float(RADIUS_PX),
        "model": _model_hash(model),
        "scale": scale,
    }
    arrays = read_cache(path, scene, fingerprint, settings) if path.exists() else None
    seq, frame = ds.frame_ids()
    if (
        arrays is not None
        and np.array_equal(arrays["seq"], seq)
        and np.array_equal(arrays["frame"], frame)
    ):
        return ds, arrays, path, False, camera
    if path.exists() and not rebuild:
        raise DataError(
            f"{path}: reference feature cache is stale (built from other data, "
            "model or settings); rebuild it (rebuild=True) or remove it"
        )
    arrays = _compute(ds, rec, frames, scale, K, source_size, extractor, edge, mode)
    write_cache(path, {"scene": scene, "data_fingerprint": fingerprint, **settings}, arrays)
    return ds, arrays, path, True, camera
