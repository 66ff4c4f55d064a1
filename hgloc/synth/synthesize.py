"""``hgloc synth``: render the room along trajectories and write it in a dataset's layout."""

from __future__ import annotations

import dataclasses
import io
import warnings
from collections import deque
from collections.abc import Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from hgloc.core.errors import DataError, HglocError
from hgloc.core.options import option, parse_ints
from hgloc.core.progress import progress as progress_bar
from hgloc.core.progress import progress_option
from hgloc.data.readers.formats import DEFAULT_FORMAT, get_format
from hgloc.synth.paths import PATH_CONVENTIONS, CameraPath, fit_room, path_convention, read_path
from hgloc.synth.render import check_image_size, intrinsics_matrix, render_frames
from hgloc.synth.trajectories import DEFAULT_FRAMES, trajectory
from hgloc.synth.writer import LAYOUTS, Frame, layout_groups, replace_problem, write_tree

__all__ = ["SynthConfig", "run_synth", "synth_scene"]

_CHUNK = 2  # frames rendered per step before their PNG encoding is queued
_PNG_LEVEL = 1  # zlib level: ~4x faster to encode than 6, files ~30% larger


@dataclass(frozen=True, kw_only=True)
class SynthConfig:
    """Everything ``hgloc synth`` takes; :func:`run_synth` runs it."""

    out: Path = option(
        parse=Path, positional=True, help="output root (the scene lands in OUT/<scene>)"
    )
    scene: str = option("synthroom", help="scene name")
    train_seqs: tuple[int, ...] = option((1, 2), parse=parse_ints, help="training sequence numbers")
    test_seqs: tuple[int, ...] = option((3,), parse=parse_ints, help="test sequence numbers")
    frames: int = option(DEFAULT_FRAMES, help="frames per sequence")
    seed: int = option(0, help="random seed")
    layout: str = option(
        DEFAULT_FORMAT,
        choices=LAYOUTS,
        help="the dataset layout to write: 7scenes (the demo's), cambridge (dataset_*.txt), "
        "colmap (sparse/0 via pycolmap, images/, test_images.txt), poses (poses.txt, images/, "
        "test_images.txt) or 12scenes (one room OUT/<apt>/<room>/ of a scene named <apt>-<room>)",
    )
    zipped: bool = option(
        False,
        help="write the official archive layout (OUT/<scene>.zip; 7scenes and cambridge; 12scenes: "
        "OUT/<apt>.zip holding <apt>/<room>/)",
    )
    overwrite: bool = option(
        False, help="replace an existing scene of that name (only one hgloc synth wrote)"
    )
    trajectory: Path | None = option(
        None,
        parse=Path,
        help="render along recorded camera paths instead of the room's own loops: the training "
        "split's poses (a pose list, a visloc/COLMAP world-to-camera list such as the pGT files, "
        "or a 7-Scenes scene folder's TrainSplit sequences); sequences and frame numbers come "
        "from the seq-XX/frame-XXXXXX names; the room is fitted around every camera (any "
        "extent within the 10 km bound: a room too large for 128 texels/m gets coarser "
        "textures, never more than a 2048x2048 atlas)",
    )
    test_trajectory: Path | None = option(
        None,
        parse=Path,
        help="--trajectory: the test split's poses (same forms; a scene folder's TestSplit "
        "sequences; default: the TestSplit of a --trajectory scene folder)",
    )
    every: int = option(1, help="--trajectory: keep every N-th frame of each sequence")
    trajectory_convention: str = option(
        "auto",
        choices=PATH_CONVENTIONS,
        help="--trajectory: how pose files store poses (auto: 9-column visloc/pGT lists "
        "world-to-camera, others camera-to-world like hgloc's pose lists; a warning when "
        "it reads --trajectory and --test-trajectory in different conventions)",
    )
    image_size: tuple[int, int] = option((480, 640), cli=False, help="(H, W) of the renders")
    progress: str = progress_option()


def run_synth(config: SynthConfig) -> Path:
    """Run :func:`synth_scene` with the settings of ``config`` (what ``hgloc synth`` does).

    Args:
        config: ``hgloc synth``'s options, one per :func:`synth_scene` argument.

    Returns:
        The scene folder or archive written.

    Raises:
        ValueError, DataError, HglocError, FileExistsError: as :func:`synth_scene`.
    """
    kwargs = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    return synth_scene(kwargs.pop("out"), **kwargs)


def _check_seqs(seqs: Iterable[int], name: str) -> list[int]:
    seqs = list(seqs)
    if not seqs:
        raise ValueError(f"{name} must list at least one sequence")
    if any(isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 1 for s in seqs):
        raise ValueError(f"{name} must be positive integers, got {seqs}")
    if len(set(seqs)) != len(seqs):
        raise ValueError(f"{name} lists a sequence twice: {seqs}")
    return [int(s) for s in seqs]


def _encode(rgb: torch.Tensor, depth_mm: torch.Tensor | None) -> tuple[bytes, bytes | None]:
    """Return the PNG bytes of one frame's colour image and (if given) 16-bit depth map."""
    from PIL import Image
    from torchvision.io import encode_png

    color = encode_png(rgb, compression_level=_PNG_LEVEL).numpy().tobytes()
    if depth_mm is None:
        return color, None
    buf = io.BytesIO()
    # PIL maps uint16 arrays to mode "I;16", which it writes as a 16-bit greyscale PNG.
    Image.fromarray(depth_mm.numpy()).save(buf, format="PNG", compress_level=_PNG_LEVEL)
    return color, buf.getvalue()


def _sequence_frames(seq: int, job: dict) -> Iterator[Frame]:
    """Yield a sequence's frames in order, rendering as it goes."""
    path: CameraPath | None = job["paths"].get(seq) if job["paths"] else None
    if path is None:
        poses, numbers = trajectory(seq, job["frames"], job["seed"]), range(job["frames"])
    else:  # recorded: write the file's poses and frame numbers, render in the room's frame
        poses, numbers = path.world_from_cam, path.frames
    room_from_world = job["room_from_world"]
    pending: deque = deque()
    pool, bar = job["pool"], job["bar"]

    def drain(keep: int) -> Iterator[Frame]:
        while len(pending) > keep:
            index, pose, work = pending.popleft()
            color, depth = work.result()
            yield Frame(seq, numbers[index], pose.numpy(), color, depth)
            bar.update(1)

    for start in range(0, len(poses), _CHUNK):
        chunk = poses[start : start + _CHUNK]
        seen = chunk if room_from_world is None else room_from_world @ chunk
        rgb, depth = render_frames(seen, job["image_size"], job["K"], room=job["room"])
        # PNG encoding runs on the pool (zlib releases the GIL) while the next chunk renders.
        for i, (img, d, pose) in enumerate(zip(rgb, depth, chunk)):
            d = d if job["depth"] else None
            pending.append((start + i, pose, pool.submit(_encode, img, d)))
        yield from drain(keep=2 * _CHUNK)
    yield from drain(keep=0)


def _check_args(train_seqs, test_seqs, frames, scene: str, layout: str) -> tuple[list, list]:
    """Return the checked training and test sequence numbers; raise ValueError on bad arguments."""
    train, test = _check_seqs(train_seqs, "train_seqs"), _check_seqs(test_seqs, "test_seqs")
    overlap = sorted(set(train) & set(test))
    if overlap:
        raise ValueError(f"train_seqs and test_seqs overlap: sequence(s) {overlap} in both")
    if isinstance(frames, bool) or not isinstance(frames, int | np.integer) or frames < 1:
        raise ValueError(f"frames must be an integer >= 1, got {frames!r}")
    if not scene or scene in (".", "..") or any(c in scene for c in "/\\"):
        raise ValueError(f"scene must be a plain folder name, got {scene!r}")
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    return train, test


def _check_conventions(train: Path, test: Path, convention: str) -> None:
    """Warn when ``auto`` reads the train and test trajectories in different conventions."""
    read_as = [path_convention(p, convention) for p in (train, test)]
    if read_as[0] != read_as[1]:
        warnings.warn(
            f"--trajectory-convention auto reads {train} as {read_as[0]} and {test} as "
            f"{read_as[1]} (a 9-column visloc/pGT list is world-to-camera, other pose lists "
            "camera-to-world): if both files hold one convention, say which with "
            "--trajectory-convention, or the two splits are rendered in different worlds",
            stacklevel=3,
        )


def _recorded(trajectory, test_trajectory, every, convention, changed: bool):
    """Return ``({"train": paths, "test": paths}, room_from_world, room)``, or None.

    None when there is no ``trajectory``; ValueError or DataError on options that do not go
    together.
    """
    if trajectory is None:
        if test_trajectory is not None or every != 1:
            raise ValueError("test_trajectory and every apply only with trajectory")
        return None
    if changed:
        raise ValueError(
            "train_seqs, test_seqs and frames do not apply with trajectory (its "
            "names give the sequences and frames; subsample with every)"
        )
    trajectory = Path(trajectory)
    if test_trajectory is None and not trajectory.is_dir():
        raise ValueError(
            f"{trajectory} is a pose file: give the test split's poses as "
            "test_trajectory (--test-trajectory)"
        )
    test_from = trajectory if test_trajectory is None else Path(test_trajectory)
    paths = {
        "train": read_path(trajectory, "train", convention, every),
        "test": read_path(test_from, "test", convention, every),
    }
    _check_conventions(trajectory, test_from, convention)
    both = sorted(set(paths["train"]) & set(paths["test"]))
    if both:
        raise DataError(
            f"{trajectory} and {test_from} both hold sequence(s) {both}: the "
            "training and test recordings must be different sequences"
        )
    poses = torch.cat([p.world_from_cam for split in paths.values() for p in split.values()])
    room_from_world, room = fit_room(poses)
    return paths, room_from_world, room


def _folders(scene: str, layout: str) -> tuple[str, ...]:
    """Return the folders of ``scene`` in ``layout`` (12-Scenes' ``apt1-kitchen``: apt1/kitchen)."""
    fmt = get_format(layout)
    return (scene,) if fmt.scene_folders is None else tuple(fmt.scene_folders(scene))


def _target(out: Path, scene: str, layout: str, zipped: bool) -> tuple[Path, str]:
    """Return the path a layout writes to and its container.

    A scene in several folders (a 12-Scenes room ``<apt>-<room>``) is ``OUT/<apt>/<room>/``,
    zipped ``OUT/<apt>.zip``; any other ``OUT/<scene>/`` or ``OUT/<scene>.zip``.
    """
    fmt, parts = get_format(layout), _folders(scene, layout)
    if not zipped:
        return out.joinpath(*parts), "folder"
    if fmt.synth_zip is None:
        # the formats of a scene archive <scene>.zip (a 12-Scenes room zips as its <apt>.zip)
        zips = [n for n in LAYOUTS if get_format(n).synth_zip and not get_format(n).scene_folders]
        raise ValueError(f"zipped applies to the {' and '.join(zips)} layouts, not {layout!r}")
    return out / f"{parts[0]}.zip", fmt.synth_zip


def synth_scene(
    out,
    *,
    scene: str = "synthroom",
    train_seqs: Iterable[int] = (1, 2),
    test_seqs: Iterable[int] = (3,),
    frames: int = DEFAULT_FRAMES,
    seed: int = 0,
    zipped: bool = False,
    image_size: tuple[int, int] = (480, 640),
    progress: bool = True,
    overwrite: bool = False,
    layout: str = DEFAULT_FORMAT,
    trajectory=None,
    test_trajectory=None,
    every: int = 1,
    trajectory_convention: str = "auto",
) -> Path:
    """Render the synthetic room along trajectories and write it in a dataset's layout.

    ``layout="7scenes"`` (the default) writes ``out/<scene>/`` (``TrainSplit.txt``,
    ``TestSplit.txt``, ``seq-XX/frame-XXXXXX.*``) or, with ``zipped``, ``out/<scene>.zip``
    nesting one ``<scene>/seq-XX.zip`` per sequence, as the official downloads do. Colour is
    8-bit RGB PNG, depth 16-bit PNG of z-depth in millimetres
    (:data:`~hgloc.synth.render.INVALID_DEPTH` outside the sensor range), poses
    camera-to-world 4x4 text files. The other layouts write the same frames (same PNG bytes,
    same poses; no depth) as Cambridge Landmarks (``zipped``: ``<scene>.zip`` holding
    ``<scene>/``), a COLMAP project (pycolmap, the true intrinsics) or a pose list; see
    :func:`hgloc.synth.writer.layout_groups`. The output appears atomically (written under a
    temporary name, then renamed); same arguments give byte-identical files.

    Args:
        out: parent folder (created if missing).
        scene: scene name: the folder or archive name.
        train_seqs: sequence numbers of the training split.
        test_seqs: sequence numbers of the test split (disjoint from ``train_seqs``).
        frames: frames per sequence (>= 1).
        seed: seed of the trajectories (the room itself never changes).
        zipped: write the official archive layout instead of folders.
        image_size: ``(H, W)``; intrinsics are the Kinect's scaled from 640 x 480.
        progress: show a tqdm progress bar.
        overwrite: replace an existing output that synth wrote instead of raising.
        layout: ``7scenes``, ``cambridge``, ``colmap`` (needs pycolmap), ``poses`` or
            ``12scenes`` (``scene`` is ``<apt>-<room>``: ``out/<apt>/<room>/``, with
            ``zipped`` ``out/<apt>.zip``; colour JPEG, depth PNG).
        trajectory: render along recorded poses instead (:func:`hgloc.synth.paths.read_path`:
            a pose file or a 7-Scenes scene folder): the training split. The sequences and
            frame numbers are the file's (``train_seqs``, ``test_seqs``, ``frames`` and
            ``seed`` then do not apply), the poses written are the file's (its world frame)
            and the room is fitted around all cameras (:func:`hgloc.synth.paths.fit_room`).
        test_trajectory: the test split's poses (default: the ``TestSplit.txt`` sequences of
            a ``trajectory`` scene folder).
        every: with ``trajectory``: keep every ``every``-th frame of each sequence.
        trajectory_convention: see :data:`hgloc.synth.paths.PATH_CONVENTIONS`.

    Returns:
        The scene folder or archive written.

    Raises:
        ValueError: bad sequence lists (empty, repeated, overlapping, not positive), frames
            < 1, bad image size, scene name or layout, ``zipped`` with colmap or poses;
            ``trajectory`` with sequence lists or ``frames``, ``test_trajectory`` or
            ``every`` without it, a pose-file ``trajectory`` without ``test_trajectory``.
        DataError: a malformed trajectory, or train and test trajectories sharing a sequence.
        HglocError: ``layout="colmap"`` without pycolmap (the message says what to install).
        FileExistsError: the output exists and ``overwrite`` is false.
        HglocError: ``overwrite`` and the output is not a scene synth wrote: a folder
            without :data:`~hgloc.synth.writer.MARKER` or holding files it does not list, an
            archive without synth's comment (a real scene is never deleted).
    """
    train, test = _check_args(train_seqs, test_seqs, frames, scene, layout)
    recorded = _recorded(
        trajectory,
        test_trajectory,
        every,
        trajectory_convention,
        changed=(train, test, frames) != ([1, 2], [3], DEFAULT_FRAMES),
    )
    paths, room_from_world, room = recorded or ({}, None, None)
    if paths:
        train, test = sorted(paths["train"]), sorted(paths["test"])
        paths = {**paths["train"], **paths["test"]}
    image_size = check_image_size(image_size)
    out = Path(out)
    target, container = _target(out, scene, layout, zipped)
    if get_format(layout).require is not None:
        get_format(layout).require(f"hgloc synth --layout {layout}")
    if (target.exists() or target.is_symlink()) and not overwrite:
        raise FileExistsError(f"{target} already exists (pass overwrite=True to replace it)")
    problem = replace_problem(target)
    if problem is not None:  # --overwrite replaces only a scene synth wrote, nothing else
        raise HglocError(f"{problem}; --overwrite replaces only a scene hgloc synth wrote")
    K = intrinsics_matrix(image_size)
    parts = _folders(scene, layout)  # zipped OUT/<apt>.zip holds <room>/...
    prefix = "".join(f"{p}/" for p in parts[1:]) if zipped else ""
    splits = {"train": train, "test": test}
    total = sum(len(p.frames) for p in paths.values()) or (len(train) + len(test)) * int(frames)
    # One render thread plus one encoding thread fill two cores; torch's own pool on top of
    # the encoder oversubscribes them and runs several times slower on a busy machine.
    threads = torch.get_num_threads()
    torch.set_num_threads(max(1, threads - 1))
    try:
        with (
            ThreadPoolExecutor(max_workers=1) as pool,
            progress_bar(total=total, mode=progress, unit="frame", desc=f"synth {scene}") as bar,
        ):
            job = {
                "frames": int(frames),
                "seed": seed,
                "image_size": image_size,
                "K": K,
                "pool": pool,
                "bar": bar,
                "depth": get_format(layout).has_depth,
                "paths": paths,
                "room_from_world": room_from_world,
                "room": room,
            }
            groups = layout_groups(
                layout,
                splits,
                lambda seq: _sequence_frames(seq, job),
                K=K.numpy(),
                image_size=image_size,
                prefix=prefix,
            )
            write_tree(target, groups, container)
    finally:
        torch.set_num_threads(threads)
    return target
