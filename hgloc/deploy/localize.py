"""Poses of image files: ``localize(LocalizeConfig(checkpoint=...), images)``.

One record per file, in order.

Every file is checked before it reaches the model, and a file that cannot be localized
gives an ``{"image", "error"}`` record while the others go on. Refused:

- a directory, a missing or unreadable file, an empty file;
- bytes that do not decode as a PNG, JPEG, WebP or (single-frame) GIF;
- a 16-bit single-channel PNG: a depth map (7-Scenes ``*.depth.png``), not a photo;
- an image whose smaller side is below the crop's larger side, ``max(crop_size)`` of the
  checkpoint (224 for the paper's models): its crop would come from an upsampled image;
- an image whose aspect ratio exceeds :data:`MAX_ASPECT` (8:1): rescaled to the
  checkpoint's smaller side, its larger side would be absurd (the centre crop would see
  a sliver of it).

Files are read by :func:`hgloc.data.images.read_image`, which decodes colour images as
prepare decodes them: grey images become RGB, 16-bit colour PNGs are reduced to 8 bits
(``v // 257``). Images are then preprocessed one by one (rescale to the checkpoint's smaller
side, centre crop, normalisation) and go through the model in batches of ``batch_size``.
Sizes in messages are width x height.

With ``samples=N`` (``hgloc localize --samples N``) each pose is the mean of ``N`` Monte Carlo
dropout passes and its record adds the spread (:mod:`hgloc.inference.dropout`). Poses come from
:class:`hgloc.inference.estimator.PoseEstimator`, as eval's do. :class:`LocalizeConfig`
and :func:`run_localize` are the ``hgloc localize`` command.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import torch

from hgloc.checkpoint import load_checkpoint, model_from_checkpoint
from hgloc.core.atomic import atomic_write, check_output, ensure_dir
from hgloc.core.devices import DEVICES, resolve_device
from hgloc.core.errors import CheckpointError, DataError, HglocError
from hgloc.core.options import at_least, check_fields, option
from hgloc.core.progress import as_mode, progress, progress_option
from hgloc.data.augment import resize_smaller_side, smaller_side_size
from hgloc.data.images import read_image
from hgloc.data.prepare.config import MAX_IMAGE_SIZE
from hgloc.data.readers.posefile import name_problem, write_poses
from hgloc.deploy.formats import FORMATS, is_our_output, visloc_name
from hgloc.evaluation.uncertainty import (
    check_samples,
    samples_option,
    seed_option,
)
from hgloc.inference.estimator import Estimate, PoseEstimator
from hgloc.inference.refinement import (
    checkpoint_refiner,
    features_option,
    max_keypoints_option,
    min_inliers_option,
    references_option,
    refined_record,
    size_problem,
)

__all__ = [
    "MAX_ASPECT",
    "LocalizeConfig",
    "check_image",
    "localize",
    "run_localize",
]

#: Largest accepted ratio of an image's larger side to its smaller side.
MAX_ASPECT = 8.0


def check_image(height: int, width: int, image_size: int, crop_size: tuple[int, int]) -> str | None:
    """Return why an image of ``height x width`` cannot be localized by a checkpoint, or None.

    ``image_size`` is the checkpoint's smaller side after rescaling and ``crop_size`` its
    ``(h, w)`` centre crop. The smaller side must be at least ``max(crop_size)`` (so the
    crop never comes from an upsampled image), the aspect ratio at most :data:`MAX_ASPECT`,
    and the crop must fit the rescaled image.

    Args:
        height: the image's height, pixels.
        width: its width, pixels.
        image_size: the checkpoint's smaller side after rescaling, pixels.
        crop_size: ``(h, w)`` of the checkpoint's centre crop, pixels.

    Returns:
        The reason (sizes given as width x height), or None when the image is accepted.
    """
    smallest = max(crop_size)
    if min(height, width) < smallest:
        return (
            f"image is {width}x{height}; the smallest accepted smaller side is {smallest} "
            "pixels for this checkpoint"
        )
    aspect = max(height, width) / min(height, width)
    if aspect > MAX_ASPECT:
        return (
            f"image is {width}x{height} (aspect ratio {aspect:.1f}:1); at most "
            f"{MAX_ASPECT:g}:1 is accepted"
        )
    h, w = smaller_side_size(height, width, image_size)
    if h < crop_size[0] or w < crop_size[1]:
        return (
            f"image is {width}x{height}: rescaled to {w}x{h}, it cannot hold the checkpoint's "
            f"{crop_size[1]}x{crop_size[0]} crop"
        )
    return None


def localize(config: LocalizeConfig, images: Iterable | None = None) -> Iterator[dict]:
    """Yield one record per image file, in the order given.

    A record is ``{"image": str, "q": [w, x, y, z], "t": [x, y, z]}``: the camera-to-world
    pose (``w >= 0``; q rounded to 7 decimals, t to 6), or ``{"image": str, "error": str}``
    for a file that cannot be localized (see the module docstring); the others go on.
    With ``samples >= 2`` the pose is the mean of that many Monte Carlo dropout passes
    (chordal mean rotation, masks from ``seed``; :mod:`hgloc.evaluation.uncertainty`) and the record
    adds ``t_spread_m`` (RMS distance of the samples' positions from the mean, metres) and
    ``r_spread_deg`` (RMS angle of the samples' rotations from the mean, degrees), rounded
    to 6 decimals. Neither depends on the batch an image is in.

    Each image gets the evaluation preprocessing of the checkpoint: rescaling so the
    smaller side matches training, a centre crop, and the training scene's normalisation.
    Crops go through the model ``batch_size`` at a time; records are yielded after each
    batch (errors right away when no image is waiting). Batching does not change the poses.

    Args:
        config: the checkpoint, ``device``, ``batch_size`` (images per forward pass),
            ``samples`` (0: one plain pass, or the number of Monte Carlo dropout passes),
            ``seed`` (of the dropout masks) and ``progress`` (images done); its ``format``
            and ``output`` are :func:`run_localize`'s.
        images: image paths (a single path is accepted too, and any iterable: records come
            as they are done); default ``config.images``.

    Raises:
        CheckpointError: the checkpoint is missing, corrupt or does not match its model.
        HglocError: ``samples`` given for a model without dropout.
    """
    images = config.images if images is None else images
    if isinstance(images, (str, os.PathLike)):
        images = [images]
    return _localize(config, images)


class _Batches:
    """Records in input order; each pending image's rescaled image is held until its batch runs."""

    def __init__(self, estimator: PoseEstimator):
        self.estimator = estimator
        self.queue: list[dict] = []
        self.images: list[torch.Tensor] = []

    def run(self) -> Iterator[dict]:
        """Run the waiting images through the estimator; yield every queued record, in order."""
        if self.images:
            self._fill(self.estimator(self.images))
        yield from self.queue
        self.queue.clear()
        self.images.clear()

    def _fill(self, est: Estimate) -> None:
        pending = [rec for rec in self.queue if rec.pop("pending", False)]
        for i, rec in enumerate(pending):
            if not bool(est.valid[i]):
                rec["error"] = (
                    "the model gave no valid pose (NaN, inf or a zero quaternion: a damaged checkpoint?)"
                )
                continue
            rec["q"] = [round(float(v), 7) for v in est.q[i]]
            rec["t"] = [round(float(v), 6) for v in est.t[i]]
            if est.refined is not None:
                rec["refined"] = refined_record(est, i)
            if est.spread:
                rec["t_spread_m"] = round(float(est.spread["t_spread_m"][i]), 6)
                rec["r_spread_deg"] = round(float(est.spread["r_spread_deg"][i]), 6)


def _localize(config: LocalizeConfig, images: Iterable) -> Iterator[dict]:

    checkpoint = config.checkpoint
    ckpt = load_checkpoint(checkpoint)
    image_size = int(ckpt["image_size"])
    if not 1 <= image_size <= MAX_IMAGE_SIZE:
        raise CheckpointError(
            f"{checkpoint}: image_size {image_size} is outside 1 to {MAX_IMAGE_SIZE} pixels "
            "(a damaged or foreign checkpoint?)"
        )
    dev = torch.device(resolve_device(config.device))
    model = model_from_checkpoint(ckpt, checkpoint)
    crop_size = tuple(int(v) for v in ckpt["crop_size"])
    try:
        estimator = PoseEstimator.from_checkpoint(
            ckpt, model, device=dev, samples=config.samples, seed=config.seed
        )
    except HglocError as err:
        raise HglocError(f"{checkpoint}: {err}") from None
    refine_size = None
    if config.refine:
        estimator.refiner = checkpoint_refiner(
            ckpt, config.checkpoint, config.data, config.scene, config
        )
        refine_size = estimator.refiner.references.image_size
    batches = _Batches(estimator)
    bar = progress(None, mode=config.progress, desc="localize", unit="image", total=_length(images))
    for image in images:
        bar.update(1)
        rec: dict = {"image": str(image)}
        try:
            rgb = read_image(image)
        except DataError as err:
            rec["error"] = str(err)
        else:
            problem = check_image(*rgb.shape[-2:], image_size, crop_size)
            if problem is not None:
                rec["error"] = problem
        batches.queue.append(rec)
        if "error" in rec:
            if not batches.images:
                yield from batches.run()
            continue
        resized = resize_smaller_side(rgb.to(dev), image_size)
        if refine_size is not None and tuple(resized.shape[-2:]) != refine_size:
            rec["error"] = size_problem(rgb.shape[-2:], resized.shape[-2:], refine_size)
            if not batches.images:
                yield from batches.run()
            continue
        batches.images.append(resized)
        rec["pending"] = True
        if len(batches.images) >= config.batch_size:
            yield from batches.run()
    yield from batches.run()
    bar.close()


def _length(items) -> int | None:
    try:
        return len(items)
    except TypeError:
        return None


@dataclass(frozen=True)
class LocalizeConfig:
    """``hgloc localize``: poses of image files, written as one of the pose formats."""

    checkpoint: Path = option(help="checkpoint file")
    images: tuple[Path, ...] = option(
        (), positional=True, nargs="+", help="image files (PNG, JPEG or WebP)"
    )
    device: str = option("auto", choices=DEVICES, help="device")
    batch_size: int = option(
        16, check=at_least(1, "a positive integer"), help="images per forward pass"
    )
    format: str = option(
        "jsonl",
        choices=tuple(FORMATS),
        help="jsonl: {image, q, t} per line; csv: image,qw,qx,qy,qz,tx,ty,tz; poses: "
        "'name qw qx qy qz tx ty tz' camera-to-world; colmap: the same line world-to-camera "
        "(hloc, visuallocalization.net); visloc: colmap's lines named "
        "seq-XX/frame-XXXXXX.color.png (the benchmark's names, for hgloc score)",
    )
    output: Path | None = option(
        None, help="write the poses to this file (atomically) instead of stdout"
    )
    samples: int = samples_option(
        "; the pose is their mean and jsonl records add t_spread_m and r_spread_deg (the "
        "other formats hold the mean pose only)"
    )
    seed: int = seed_option()
    refine: bool = option(
        False,
        help="refine each pose against the training frames' RGB-D of --data (hgloc.refine: "
        "features matched, lifted with depth, PnP-RANSAC); jsonl records add 'refined'",
    )
    data: Path | None = option(
        None,
        help="with --refine: the folder 'hgloc prepare --depth' wrote (its training split is the map)",
    )
    scene: str | None = option(None, help="with --refine: the scene (default: the checkpoint's)")
    features: str = features_option()
    references: int = references_option()
    max_keypoints: int = max_keypoints_option()
    min_inliers: int = min_inliers_option()
    progress: str = progress_option()

    def __post_init__(self):
        """Make paths of the path fields and check the settings, before any work.

        Raises:
            ValueError: ``refine`` without ``data``, ``data`` or ``scene`` without ``refine``,
                a bad ``samples``, an unknown ``format``, or a field its option refuses.
        """
        fix = object.__setattr__
        fix(self, "checkpoint", Path(self.checkpoint))
        if self.data is not None:
            fix(self, "data", Path(self.data))
        if self.refine and self.data is None:
            raise ValueError(
                "--refine needs --data: the prepared scene whose training frames are the map"
            )
        if not self.refine and (self.data is not None or self.scene is not None):
            raise ValueError("--data and --scene are for --refine only")
        images = [self.images] if isinstance(self.images, (str, os.PathLike)) else self.images
        fix(self, "images", tuple(Path(p) for p in images))
        if self.output is not None:
            fix(self, "output", Path(self.output))
        check_samples(self.samples)
        fix(self, "progress", as_mode(self.progress))
        if self.format not in FORMATS:
            raise ValueError(f"unknown format {self.format!r}: expected {', '.join(FORMATS)}")
        check_fields(self, by="field")  # batch_size, device: their option(check=...), choices


def _name(config: LocalizeConfig, image) -> str:
    return visloc_name(image) if config.format == "visloc" else str(image)


def _check_names(config: LocalizeConfig) -> None:

    fmt, _ = FORMATS[config.format]
    if fmt == "jsonl":  # names go into the file as given: check them before any work
        return
    seen: set[str] = set()
    for name in (_name(config, p) for p in config.images):
        problem = name_problem(name, fmt)
        if problem is not None:
            raise ValueError(f"--format {config.format} cannot hold the image name {problem}")
        if name in seen:
            raise ValueError(f"{name} is given twice; --format {config.format} needs unique names")
        seen.add(name)


def _full_records(config: LocalizeConfig) -> bool:
    """Whether records go out whole (spreads, refinement) rather than as ``image, q, t``."""
    return bool(config.samples or config.refine) and FORMATS[config.format][0] == "jsonl"


def _jsonl_with_spread(f, records: Iterable[dict]) -> int:
    n = 0
    for rec in records:
        f.write(json.dumps(rec) + "\n")
        f.flush()
        n += 1
    return n


def _check_output(config: LocalizeConfig) -> None:
    """Check ``--output`` by the output rule (:func:`hgloc.core.atomic.check_output`) first."""
    out = config.output
    if out.is_dir():
        raise HglocError(f"--output {out} is a directory")
    inputs = [("the checkpoint (--checkpoint)", config.checkpoint)]
    inputs += [("one of the input images", image) for image in config.images]
    check_output(
        out,
        lambda p: is_our_output(p, config.format),
        f"a localize output (--format {config.format})",
        inputs=inputs,
    )
    ensure_dir(out.parent, "--output folder", create=False)


class _NothingProduced(Exception):
    """Raised inside a write when no pose came: the output is left as it was."""


def _write_output(config: LocalizeConfig, poses: Iterable[dict], stderr) -> int:
    """Write the poses to ``config.output`` atomically; leave it untouched if there are none."""
    fmt, convention = FORMATS[config.format]
    spread = _full_records(config)
    count: list[int] = []

    def write(tmp):
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            n = _jsonl_with_spread(f, poses) if spread else write_poses(f, poses, convention, fmt)
        if not n:
            raise _NothingProduced
        count.append(n)

    ensure_dir(config.output.parent, "--output folder")
    try:
        atomic_write(config.output, write)
    except _NothingProduced:
        print(
            f"hgloc localize: no pose to write: {config.output} was left as it was",
            file=stderr,
            flush=True,
        )
        return 0
    return count[0]


def run_localize(config: LocalizeConfig, *, stdout=None, stderr=None) -> tuple[int, int]:
    """Run ``hgloc localize``: write the poses of ``config.images``; return ``(written, failed)``.

    Poses go to ``config.output`` (atomically) or ``stdout`` in ``config.format``; each
    file that cannot be localized is reported on ``stderr`` as ``hgloc localize: FILE: why``
    while the others go on. With ``samples`` and the ``jsonl`` format, records carry the
    spreads (:func:`localize`). ``output`` follows the output rule (docs/security.md):
    written only if missing or a previous localize output of that format, never the
    checkpoint, an input image, a device, a FIFO or a symlink out of its folder, and left
    untouched when no image gave a pose.

    Args:
        config: the checkpoint, the images and how to write their poses.
        stdout: where the poses go without ``output`` (default: ``sys.stdout``).
        stderr: where the failed images are reported (default: ``sys.stderr``).

    Raises:
        ValueError: an image name the format cannot hold, or a repeated one (before any work).
        HglocError: ``output`` is refused (before any work, naming it); a bad checkpoint.
    """
    stdout = sys.stdout if stdout is None else stdout
    stderr = sys.stderr if stderr is None else stderr
    fmt, convention = FORMATS[config.format]
    _check_names(config)
    if config.output is not None:
        _check_output(config)
    records = localize(config)
    failed = 0

    def poses():
        nonlocal failed
        for rec in records:
            if "error" in rec:
                failed += 1
                print(f"hgloc localize: {rec['image']}: {rec['error']}", file=stderr, flush=True)
            else:
                yield {**rec, "image": _name(config, rec["image"])}

    if config.output is not None:
        return _write_output(config, poses(), stderr), failed
    if _full_records(config):
        return _jsonl_with_spread(stdout, poses()), failed
    return write_poses(stdout, poses(), convention, fmt), failed
