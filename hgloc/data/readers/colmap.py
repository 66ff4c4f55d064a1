"""COLMAP reconstructions (``sparse/0``-style models, text or binary) with their image folder.

Read with pycolmap, an optional dependency (``pip install "hgloc[colmap]"``). COLMAP stores
``cam_from_world`` (world-to-camera): ``x_cam = R x_world + t``; hgloc's camera-to-world
pose is its inverse, ``q = R^T`` as a quaternion and ``t = -R^T t`` (the camera centre,
:meth:`pycolmap.Image.projection_center`). Model units are whatever the reconstruction
used: ``--scale`` (metres per model unit) turns them into metres, otherwise the manifest's
``units`` is ``model units``. The test split is chosen by ``--test-list`` or
``--test-glob``, never interleaved. Images without a pose (not registered) are not frames.
Image names must stay inside the image folder (no ``..``, absolute path or symlink out of
it); zero, non-finite or non-unit quaternions, non-finite translations, centres beyond
:data:`~hgloc.data.readers.fields.MAX_POSITION_M` and names listed twice are errors naming
``images.txt``/``frames.txt`` and the line (``images.bin`` and the image id for binary
models).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np

from hgloc.core.errors import DataError, HglocError
from hgloc.data.readers.access import FolderTree, check_scene_name
from hgloc.data.readers.imagelist import ImageListScene, split_rows
from hgloc.data.readers.posefile import UNIT_TOLERANCE
from hgloc.data.readers.poselist import check_scale
from hgloc.data.readers.registry import (
    FormatDescriptor,
    Selection,
    register_format,
    single_scene,
)
from hgloc.geometry import invert_pose, matrix_to_pose

__all__ = [
    "INSTALL",
    "ColmapScene",
    "find_model",
    "open_model",
    "read_model",
    "read_model_table",
    "require_pycolmap",
    "write_model",
]

#: What to install for ``--format colmap`` and ``hgloc synth --layout colmap``.
INSTALL = 'pip install "hgloc[colmap]"  (or: pip install pycolmap)'
_MODEL_FILES = (("cameras.bin", "images.bin"), ("cameras.txt", "images.txt"))


def require_pycolmap(what: str = "--format colmap"):
    """Return the ``pycolmap`` module, or raise :class:`HglocError` saying what to install.

    Args:
        what: what needs pycolmap, the message's start (``--format colmap``).
    """
    try:
        import pycolmap
    except ImportError:
        raise HglocError(
            f"{what} reads and writes COLMAP models with pycolmap, which is not installed: "
            f"{INSTALL}"
        ) from None
    return pycolmap


def _is_model(path: Path) -> bool:
    return any(all((path / f).is_file() for f in files) for files in _MODEL_FILES)


def find_model(root: str | os.PathLike) -> Path | None:
    """Return the model folder of a COLMAP project, or None when there is none.

    The first of ``ROOT/sparse/0``, ``ROOT/sparse`` and ``ROOT`` itself that holds
    ``cameras.bin`` and ``images.bin`` (or ``cameras.txt`` and ``images.txt``).

    Args:
        root: the project folder, or the model folder itself.
    """
    root = Path(root)
    for cand in (root / "sparse" / "0", root / "sparse", root):
        if cand.is_dir() and _is_model(cand):
            return cand
    return None


def _project(model: Path) -> Path:
    """Return the project folder of a model folder (``proj/sparse/0`` -> ``proj``)."""
    if model.parent.name == "sparse":
        return model.parent.parent
    if model.name == "sparse":
        return model.parent
    return model


def _text_locations(model: Path) -> tuple[dict[int, str], dict[int, str]]:
    """Return ``({image id: "images.txt:LINE"}, {frame id: "frames.txt:LINE"})``, for messages.

    Both are empty for a binary model.
    """
    images: dict[int, str] = {}
    frames: dict[int, str] = {}
    path = model / "images.txt"
    if path.is_file():
        lines = path.read_bytes().decode("utf-8-sig", errors="replace").split("\n")
        content = [(n, ln) for n, ln in enumerate(lines, 1) if not ln.lstrip().startswith("#")]
        for n, ln in content[::2]:  # an image line, then its (possibly empty) points line
            head = ln.split(maxsplit=1)
            if head and head[0].isdigit():
                images[int(head[0])] = f"{path}:{n}"
    path = model / "frames.txt"
    if path.is_file():
        text = path.read_bytes().decode("utf-8-sig", errors="replace")
        for n, ln in enumerate(text.split("\n"), 1):
            head = ln.split(maxsplit=1)
            if head and head[0].isdigit():
                frames[int(head[0])] = f"{path}:{n}"
    return images, frames


@contextlib.contextmanager
def _readable(model: Path):
    """Yield ``model``, or a temporary copy of it without the UTF-8 BOMs of its text files.

    COLMAP's parser takes a BOM for part of the first value; the input is never modified.
    """
    texts = [p for p in model.glob("*.txt") if p.is_file()]
    if not any(p.read_bytes()[:3] == b"\xef\xbb\xbf" for p in texts):
        yield model
        return
    with tempfile.TemporaryDirectory(prefix="hgloc-colmap-") as tmp:
        for p in model.iterdir():
            if p.is_file() and p.suffix in (".txt", ".bin"):
                data = p.read_bytes()
                if p.suffix == ".txt" and data[:3] == b"\xef\xbb\xbf":
                    data = data[3:]
                (Path(tmp) / p.name).write_bytes(data)
        yield Path(tmp)


def read_model(model: str | os.PathLike) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Return ``(names, q (N, 4), t (N, 3))``: camera-to-world poses of the registered images.

    :func:`read_model_table` without the locations; the checks and errors are the same.

    Args:
        model: the model folder (``sparse/0``, text or binary; :func:`find_model`).
    """
    names, q, t, _ = read_model_table(model)
    return names, q, t


def read_model_table(
    model: str | os.PathLike,
) -> tuple[list[str], np.ndarray, np.ndarray, list[str]]:
    """Return ``(names, q (N, 4), t (N, 3), wheres)``: the registered images' poses.

    ``q`` is camera-to-world wxyz with ``w >= 0``, ``t`` the camera centre (model units),
    float64, in image id order; ``wheres[i]`` names the image's row (``images.txt:LINE``,
    or ``images.bin (image id N)``). A UTF-8 BOM at the start of a text file is accepted.
    Images without a pose (not registered) are left out.

    Args:
        model: the model folder (``sparse/0``, text or binary; :func:`find_model`).

    Raises:
        HglocError: pycolmap is not installed (the message says what to install).
        DataError: the folder is not a readable model; or, naming the file and line (text)
            or image id (binary): a quaternion that is zero, not finite or off unit norm by
            more than :data:`~hgloc.data.readers.posefile.UNIT_TOLERANCE` (COLMAP would
            silently normalise it), a non-finite translation, an image name listed twice.
    """
    import torch

    pycolmap = require_pycolmap()
    model = Path(model)
    try:
        with _readable(model) as readable:
            rec = pycolmap.Reconstruction(str(readable))
    except Exception as err:  # pycolmap raises RuntimeError/ValueError for broken models
        raise DataError(f"{model}: not a readable COLMAP model ({err})") from None
    text_images, text_frames = _text_locations(model)
    names, mats, wheres = [], [], []
    first: dict[str, str] = {}
    for image_id, image in sorted(rec.images.items()):
        where = text_images.get(image_id, f"{model / 'images.bin'} (image id {image_id})")
        if image.name in first:
            raise DataError(
                f"{where}: image name {image.name!r} is listed twice (first at {first[image.name]})"
            )
        first[image.name] = where
        has_pose = getattr(image, "has_pose", True)
        if not (has_pose() if callable(has_pose) else has_pose):
            continue
        cam_from_world = image.cam_from_world
        if callable(cam_from_world):  # a method in pycolmap >= 3.12
            cam_from_world = cam_from_world()
        frame_id = getattr(image, "frame_id", None)
        pose_at = text_frames.get(frame_id, where) if frame_id is not None else where
        if frame_id is not None and text_frames:
            pose_at = f"{pose_at} (frame of image {image.name!r})"
        _check_rigid(cam_from_world, pose_at)
        M = np.asarray(cam_from_world.matrix(), dtype=np.float64)  # (3, 4): [R | t]
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = M[:, :3].T, -M[:, :3].T @ M[:, 3]  # world_from_cam
        names.append(image.name)
        mats.append(T)
        wheres.append(where)
    if not names:
        return [], np.zeros((0, 4)), np.zeros((0, 3)), []
    q, t = matrix_to_pose(torch.from_numpy(np.stack(mats)))
    return names, q.numpy(), t.numpy(), wheres


def _check_rigid(cam_from_world, where: str) -> None:
    """Raise :class:`DataError` for a stored pose that cannot be a rigid motion.

    A quaternion that is not finite or off unit norm (checked before COLMAP's matrix hides
    it), or a non-finite translation.
    """
    quat = np.asarray(cam_from_world.rotation.quat, dtype=np.float64)  # xyzw, as stored
    norm = float(np.linalg.norm(quat))
    if not np.isfinite(quat).all() or abs(norm - 1) > UNIT_TOLERANCE:
        raise DataError(
            f"{where}: quaternion (w x y z) {quat[3]:g} {quat[0]:g} {quat[1]:g} {quat[2]:g} has "
            f"norm {norm:.6g}, not 1 (tolerance {UNIT_TOLERANCE:g}): not a rotation"
        )
    t = np.asarray(cam_from_world.translation, dtype=np.float64)
    if not np.isfinite(t).all():
        raise DataError(f"{where}: translation {' '.join(f'{v:g}' for v in t)} is not finite")


def write_model(
    model: str | os.PathLike, names, q, t, K, image_size, *, binary: bool = True
) -> Path:
    """Write a COLMAP model of images with known camera-to-world poses and one pinhole camera.

    Args:
        model: the folder (created); ``cameras``, ``images``, ``points3D`` (empty), and with
            pycolmap 4 ``rigs`` and ``frames``, as ``.bin`` (or ``.txt`` with ``binary=False``).
        names: image names, relative to the image folder; image ids are 1, 2, ... in order.
        q: ``(N, 4)`` camera-to-world quaternions ``(w, x, y, z)``.
        t: ``(N, 3)`` camera-to-world translations (the camera centres).
        K: ``(3, 3)`` intrinsics (a ``PINHOLE`` camera: fx, fy, cx, cy).
        image_size: ``(H, W)`` of the images.
        binary: write ``.bin`` files; False writes ``.txt`` files.

    Returns:
        The model folder.
    """
    pycolmap = require_pycolmap("writing a COLMAP model")

    model = Path(model)
    model.mkdir(parents=True, exist_ok=True)
    K = np.asarray(K, dtype=np.float64)
    h, w = (int(v) for v in image_size)
    rec = pycolmap.Reconstruction()
    camera = pycolmap.Camera(
        camera_id=1, model="PINHOLE", width=w, height=h, params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]]
    )
    rec.add_camera_with_trivial_rig(camera)
    import torch

    q_cw, t_cw = invert_pose(
        torch.as_tensor(np.asarray(q, np.float64)), torch.as_tensor(np.asarray(t, np.float64))
    )
    for i, name in enumerate(names):
        qw, qx, qy, qz = q_cw[i].tolist()
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(np.array([qx, qy, qz, qw])), t_cw[i].numpy())
        image = pycolmap.Image(name=name, camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(image, pose)
    (rec.write_binary if binary else rec.write_text)(str(model))
    return model


class ColmapScene(ImageListScene):
    """A COLMAP model and its image folder."""

    dataset = "colmap"
    layout = "folder"


def open_model(
    root: str | os.PathLike,
    name: str | None = None,
    *,
    images: str | os.PathLike | None = None,
    split: dict,
    scale: float | None = None,
) -> ColmapScene:
    """Return the scene of a COLMAP project or model folder.

    Args:
        root: the project (holding ``sparse/0`` or ``sparse``) or the model folder itself.
        name: scene name (default: the project folder's name).
        images: the image folder (default: ``images/`` of the project).
        split: ``{"test_list": FILE or None, "test_glob": PATTERN or None}``.
        scale: metres per model unit; without it the units are ``model units``.

    Raises:
        HglocError: pycolmap is not installed.
        DataError: no model, no image folder, or a bad test split.
    """
    require_pycolmap()
    root = Path(root)
    model = find_model(root)
    if model is None:
        raise DataError(
            f"no COLMAP model in {root}: expected {root}/sparse/0/, {root}/sparse/ or {root} "
            "holding cameras.bin and images.bin (or the .txt files)"
        )
    project = _project(model)
    name = check_scene_name(name or project.resolve().name)
    if images is None:
        images = project / "images"
        if not images.is_dir():
            raise DataError(f"scene {name!r}: no image folder {images}: pass --images DIR")
    images = Path(images)
    if not images.is_dir():
        raise DataError(f"scene {name!r}: image folder {images} is not a folder (--images)")
    value = check_scale(scale)
    names, q, t, wheres = read_model_table(model)
    if not names:
        raise DataError(f"{model}: no registered image (no image has a pose)")
    rows = split_rows(
        names, q, t, split=split, scene=name, source=model, scale=value, wheres=wheres
    )
    scene = ColmapScene(model, name, FolderTree(images, f"scene {name!r}: "), rows)
    scene.units = "m" if scale is not None else "model units"
    scene.images = images
    return scene


def _detect(root: Path) -> list[str]:
    model = find_model(root)
    return [] if model is None else [str(model)]


def _open_format(desc: FormatDescriptor, sel: Selection, stack: contextlib.ExitStack) -> list:
    """``prepare --format colmap``: the one scene of ``--root``'s model."""
    name = single_scene(sel.scenes, desc.name)
    if sel.root is None:
        raise DataError(f"--format {desc.name} needs --root (the project or model folder)")
    split = {"test_list": sel.test_list, "test_glob": sel.test_glob}
    src = open_model(sel.root, name, images=sel.images, split=split, scale=sel.scale)
    return [stack.enter_context(src)]


register_format(
    FormatDescriptor(
        name="colmap",
        title="COLMAP model",
        what="a COLMAP model (sparse/0 with cameras and images files)",
        open=_open_format,
        detect=_detect,
        order=2,
        options=frozenset({"images", "test_list", "test_glob", "scale"}),
        test_split=False,
        points3d=True,
        require=require_pycolmap,
    )
)
