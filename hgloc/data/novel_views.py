"""Novel views for training: part of a batch replaced by views warped from its own RGB-D frames.

``hgloc train --novel-views P`` replaces a fraction ``P`` of every batch (uint8 images, as
:class:`hgloc.data.shards.ShardDataset` gives them with ``depth=True``) by the same frames
seen from a randomly moved camera (:func:`hgloc.views.random_perturbation`, then
:func:`hgloc.views.warp_view`), labelled with the moved camera's pose
(:func:`hgloc.views.moved_label`), before the crop/normalise pipeline of
:mod:`hgloc.data.augment`. A view whose valid fraction is below ``min_valid`` is dropped
and the original frame kept. Invalid pixels take the scene mean, so that they normalise to
(about: the uint8 rounding leaves at most ``0.5 / 255 / std``) zero.

The camera comes from the manifest's ``depth`` block (``hgloc prepare --depth``,
:func:`depth_camera`): the colour intrinsics at the stored size, and ``label_from_color``
for the dataset's own poses (7-Scenes: the depth camera's, ``inv(COLOR_FROM_DEPTH)``;
12-Scenes and ``hgloc synth``: the identity). The pGT pose sets (``--pose-source sfm|dslam``) are
colour-camera poses: identity.
"""

from __future__ import annotations

import torch

from hgloc.core.errors import DataError
from hgloc.data.prepare.schema import MANIFEST_NAME
from hgloc.views import moved_label, random_perturbation, warp_view

__all__ = [
    "MAX_VIEW_ROT_DEG",
    "MAX_VIEW_SHIFT_M",
    "NovelViews",
    "check_depth",
    "check_view_motion",
    "depth_camera",
    "smallest_fraction",
]

#: Pose sets whose poses are those of the camera the manifest's ``label_from_color`` is for.
_OWN_POSES = (None, "original")
#: Frames whose depth :func:`check_depth` reads (evenly spaced over the split).
DEPTH_SAMPLES = 32
#: A stored depth of 65535 mm is no measurement (the raw maps' invalid code); prepare
#: writes 0 for it, but a shard written otherwise may hold it.
_NO_DEPTH = 65535


#: The largest ``--view-shift`` (metres) and ``--view-rot`` (degrees) of train and views: a
#: view moved further than a few metres or turned past 180 degrees shows nothing of its frame.
MAX_VIEW_SHIFT_M = 10.0
MAX_VIEW_ROT_DEG = 180.0


def check_view_motion(shift_m: float, rot_deg: float) -> None:
    """Check ``--view-shift`` and ``--view-rot`` of ``hgloc train`` and ``hgloc views``.

    Both must be finite, with ``0 <= shift_m <= MAX_VIEW_SHIFT_M`` and
    ``0 <= rot_deg <= MAX_VIEW_ROT_DEG``.

    Args:
        shift_m: ``--view-shift``, the largest camera-centre displacement in metres.
        rot_deg: ``--view-rot``, the largest camera rotation in degrees.

    Raises:
        ValueError: naming the flag, its value and the bounds (a usage error, exit 2).
    """
    for flag, value, top, unit in (
        ("--view-shift", shift_m, MAX_VIEW_SHIFT_M, "metres"),
        ("--view-rot", rot_deg, MAX_VIEW_ROT_DEG, "degrees"),
    ):
        if not 0 <= value <= top:  # NaN fails every comparison
            raise ValueError(f"{flag} must be a finite value from 0 to {top:g} {unit}, got {value}")


def smallest_fraction(batch: int) -> float:
    """The smallest ``--novel-views`` that replaces one frame of a ``batch``-frame batch.

    Args:
        batch: the batch size in frames.
    """
    return 0.5 / batch


def check_depth(dataset, min_valid: float, where: str, samples: int = DEPTH_SAMPLES) -> float:
    """Return the best valid-depth fraction of up to ``samples`` frames of ``dataset``.

    A warped view has depth only where its frame had some, so when no sampled frame has
    depth on at least ``min_valid`` of its pixels (and on any pixel at all), every view
    would be dropped (or, at ``min_valid`` 0, be the fill colour): training with novel
    views would silently be training without them.

    Args:
        dataset: a split read with depth (``ShardDataset(..., depth=True)``): its samples
            have ``depth`` ``(1, H, W)`` millimetres.
        min_valid: ``--view-min-valid``.
        where: the prepared scene, for messages.
        samples: how many frames, evenly spaced, are read.

    Raises:
        DataError: naming ``where``, when the depth leaves no usable view.
    """
    n = len(dataset)
    picks = sorted({int(i) for i in torch.linspace(0, max(n - 1, 0), min(samples, n))})
    best = 0.0
    for i in picks:
        d = dataset[i]["depth"]
        best = max(best, ((d > 0) & (d < _NO_DEPTH)).float().mean().item())
    if best == 0.0 or best < min_valid:
        raise DataError(
            f"{where}: --novel-views: the depth maps leave no usable view: of {len(picks)} "
            f"training frames read, the best has depth on {100 * best:.1f}% of its pixels "
            f"(0 and {_NO_DEPTH} are no measurement), --view-min-valid {min_valid:g} needs "
            f"{100 * min_valid:g}% and a view needs some: prepare the scene with depth maps "
            "that have measurements (`hgloc prepare --depth`), or train without --novel-views"
        )
    return best


def depth_camera(manifest: dict, where, pose_source: str | None = None) -> dict:
    """Return ``{"K": (3, 3), "label_from_color": (4, 4) or None}`` of a prepared scene.

    Args:
        manifest: the scene's manifest.
        where: the scene's folder, for messages.
        pose_source: the pose set the labels come from (``ShardDataset.pose_source``; None
            or ``original``: the dataset's own).

    Raises:
        DataError: the scene has no depth, or depth prepared before it was registered to
            the colour camera; the message says to run ``hgloc prepare --depth``.
    """
    block = manifest.get("depth")
    if not isinstance(block, dict) or block.get("registered") is not True:
        why = "no depth maps" if not block else "depth not registered to the colour camera"
        raise DataError(
            f"{where}/{MANIFEST_NAME}: {why} (novel views need depth in the colour camera): "
            "prepare the scene again with `hgloc prepare --depth`"
        )
    k = block["intrinsics"]
    K = torch.tensor([[k["fx"], 0.0, k["cx"]], [0.0, k["fy"], k["cy"]], [0.0, 0.0, 1.0]])
    label = torch.tensor(block["label_from_color"], dtype=torch.float64)
    if pose_source not in _OWN_POSES:
        label = torch.eye(4, dtype=torch.float64)  # the pGT poses are the colour camera's
    identity = torch.equal(label, torch.eye(4, dtype=label.dtype))
    return {"K": K, "label_from_color": None if identity else label}


class NovelViews:
    """Replace ``fraction`` of a uint8 batch by warped views, with their labels."""

    def __init__(
        self,
        K,
        label_from_color,
        mean,
        *,
        fraction: float,
        shift_m: float,
        rot_deg: float,
        min_valid: float,
    ):
        """Build the replacer.

        Args:
            K: ``(3, 3)`` colour intrinsics at the stored image size, pixels
                (:func:`depth_camera`).
            label_from_color: ``(4, 4)`` colour camera in the label camera's frame, or None
                (identity), see :func:`hgloc.views.moved_pose`.
            mean: the scene's per-channel (RGB) mean, 0..1 scale: the value of invalid pixels.
            fraction: share of each batch replaced, in ``[0, 1]`` (rounded to whole frames).
            shift_m: largest camera-centre displacement, metres (``--view-shift``).
            rot_deg: largest camera rotation, degrees (``--view-rot``).
            min_valid: smallest valid-pixel fraction of a view that is used (smaller ones
                are dropped and their frame kept).
        """
        self.K, self.label_from_color = K.float(), label_from_color
        self.mean = torch.as_tensor(mean, dtype=torch.float32)
        self.fraction, self.shift_m, self.rot_deg = fraction, shift_m, rot_deg
        self.min_valid = min_valid

    def count(self, batch: int) -> int:
        """Frames replaced in a batch of ``batch`` (``round(fraction * batch)``, half up).

        Args:
            batch: the batch size in frames.
        """
        return min(batch, int(self.fraction * batch + 0.5))

    def warp(self, image_u8, depth_mm, q, t, generator: torch.Generator):
        """Return ``(image_u8, q, t, valid fraction (n,))`` of ``n`` warped views (all of them).

        No view is dropped here: :meth:`__call__` compares the valid fractions to
        ``min_valid``.

        Args:
            image_u8: uint8 frames ``(n, 3, H, W)``.
            depth_mm: their depth ``(n, 1, H, W)`` in millimetres (0 and 65535: none).
            q: ``(n, 4)`` label quaternions (camera-to-world, w first).
            t: ``(n, 3)`` label camera centres, metres.
            generator: the CPU generator the camera motions are drawn from.
        """
        n, device = image_u8.shape[0], image_u8.device
        motion = random_perturbation(generator, n, self.shift_m, self.rot_deg, device=device)
        K = self.K.to(device).expand(n, 3, 3)
        fill = self.mean.to(device)
        depth = torch.where(depth_mm >= _NO_DEPTH, 0, depth_mm).float() / 1000.0
        warped, valid = warp_view(image_u8.float() / 255, depth, K, motion, fill=fill)
        out = (warped * 255).round_().clamp_(0, 255).to(torch.uint8)
        label = self.label_from_color
        q2, t2 = moved_label(
            q.double(), t.double(), motion.double(), None if label is None else label.to(device)
        )
        return out, q2.to(q.dtype), t2.to(t.dtype), valid.flatten(1).float().mean(1)

    def __call__(self, image_u8, depth_mm, q, t, generator: torch.Generator):
        """Return the batch with its first ``count(B)`` frames replaced by their warped views.

        Only views valid on at least ``min_valid`` of their pixels replace their frame; the
        inputs are not modified (the result is a copy when anything is replaced).

        Args:
            image_u8: uint8 batch ``(B, 3, H, W)``.
            depth_mm: its depth ``(B, 1, H, W)`` in millimetres (0 and 65535: none).
            q: ``(B, 4)`` label quaternions (camera-to-world, w first).
            t: ``(B, 3)`` label camera centres, metres.
            generator: the CPU generator the camera motions are drawn from.

        Returns:
            ``(image_u8, q, t, replaced)``: the batch and its labels, and how many frames
            were replaced (a 0-dim long tensor on the batch's device).
        """
        n = self.count(image_u8.shape[0])
        if n == 0:
            return image_u8, q, t, torch.zeros((), dtype=torch.long, device=image_u8.device)
        img, q2, t2, frac = self.warp(image_u8[:n], depth_mm[:n], q[:n], t[:n], generator)
        ok = frac >= self.min_valid
        image_u8, q, t = image_u8.clone(), q.clone(), t.clone()
        image_u8[:n] = torch.where(ok[:, None, None, None], img, image_u8[:n])
        q[:n] = torch.where(ok[:, None], q2, q[:n])
        t[:n] = torch.where(ok[:, None], t2, t[:n])
        return image_u8, q, t, ok.sum()
