"""The deployable model: a checkpoint's network with localize's preprocessing inside.

:class:`DeployModel` takes **uint8 RGB images ``(B, H, W, 3)``** exactly as the camera wrote
them, at one fixed size ``H x W`` (any batch size ``B``), and returns the camera-to-world pose
**``q (B, 4)``** (unit quaternion ``w, x, y, z`` with ``w >= 0``) and **``t (B, 3)``** (the
camera centre in world coordinates, metres). Inside, as ``hgloc localize`` does it: the
antialiased bilinear rescale to the checkpoint's smaller side
(:func:`hgloc.data.augment.resize_smaller_side`: the same ATen op,
``_upsample_bilinear2d_aa`` on uint8), the centre crop, the scene's normalisation, the model,
and the canonical sign. It is independent of the file it is serialised to
(:mod:`hgloc.deploy.export` writes it as a ``torch.export`` program and as ONNX).

The resize in ONNX. onnxruntime's antialiased ``Resize`` on uint8 rounds differently from
torch's (about 0.2% of the pixels off by one level, which moved an untrained model's ``t`` by
~2e-3), so the ONNX graph does not use it: it computes torch's uint8 kernel exactly
(:class:`ExactAAResize`: the kernel's int16 fixed-point weights as two matrix products in
float64, where every partial sum is an exact integer, then its rounding and clamping after
each pass). It is bit-identical to ``torch.nn.functional.interpolate(uint8, antialias=True)``
(tests check it on several sizes) and costs ~0.5 GFLOP (float64) per 640x480 image.

The input size is the scene's source image size (:func:`source_image_size`): taken from the
checkpoint when it records ``source_image_size`` (every run's checkpoint does, where the
manifest knew it), else from the manifest of the data it was trained on
(``train_config.data/<scene>/manifest.json``; a relative ``data`` of an older run is also
looked for relative to where that run trained), else it must be given
(``hgloc export --input-size HxW``; it also overrides the recorded size, for a camera of
another resolution).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from hgloc.checkpoint import load_checkpoint, model_from_checkpoint
from hgloc.core.errors import HglocError
from hgloc.data.augment import EvalTransform, smaller_side_size
from hgloc.deploy.localize import check_image
from hgloc.inference.estimator import PoseNetwork

__all__ = [
    "DeployModel",
    "ExactAAResize",
    "aa_resize_weights",
    "build_deploy_model",
    "source_image_size",
]


def aa_resize_weights(n_in: int, n_out: int) -> tuple[torch.Tensor, int]:
    """Return ``(W (n_out, n_in) float64, precision)``: torch's uint8 antialiased bilinear weights.

    As ATen's ``_compute_index_ranges_int16_weights`` (align_corners False, no scale factor):
    PIL's support and centring, the triangle filter, weights normalised in float64 then
    rounded to integers at the largest precision (bits) under which the largest fits int16.
    An output sample is ``clamp((W @ x + 2**(precision - 1)) >> precision, 0, 255)``.

    Args:
        n_in: the input length along the axis, pixels.
        n_out: the output length, pixels.
    """
    import math

    scale = n_in / n_out
    support = scale if scale >= 1.0 else 1.0  # (interp_size 2) * 0.5, widened when downscaling
    max_interp = int(math.ceil(support)) * 2 + 1
    invscale = 1.0 / scale if scale >= 1.0 else 1.0
    rows, wt_max = [], 0.0
    for i in range(n_out):
        center = scale * (i + 0.5)
        xmin = max(int(center - support + 0.5), 0)
        xsize = min(max(min(int(center + support + 0.5), n_in) - xmin, 0), max_interp)
        ws = []
        for j in range(xsize):
            x = abs((j + xmin - center + 0.5) * invscale)
            ws.append(1.0 - x if x < 1.0 else 0.0)
        total = 0.0
        for v in ws:
            total += v
        if total != 0.0:
            ws = [v / total for v in ws]
            wt_max = max([wt_max, *ws])
        rows.append((xmin, ws))
    precision = 0
    while precision < 22 and int(0.5 + wt_max * (1 << (precision + 1))) < (1 << 15):
        precision += 1
    weights = torch.zeros(n_out, n_in, dtype=torch.float64)
    for i, (xmin, ws) in enumerate(rows):
        for j, v in enumerate(ws):
            v *= 1 << precision
            weights[i, xmin + j] = int(-0.5 + v) if v < 0 else int(0.5 + v)
    return weights, precision


class ExactAAResize(nn.Module):
    """torch's uint8 antialiased bilinear resize, bit for bit, as matrix products (for ONNX).

    Input ``(B, C, H, W)`` (uint8 values, any dtype); output float64 ``(B, C, h, w)`` holding
    the integers ``F.interpolate(x_uint8, (h, w), mode="bilinear", antialias=True)`` gives.
    The width pass runs first and is rounded to uint8 before the height pass, as ATen does.
    """

    def __init__(self, in_size, out_size):
        """Build the resize of one fixed size to another.

        Args:
            in_size: ``(H, W)`` of the input, pixels.
            out_size: ``(h, w)`` of the output, pixels (an axis of equal size is not resized).
        """
        super().__init__()
        (H, W), (h, w) = tuple(in_size), tuple(out_size)
        self.passes = []
        if w != W:
            ww, pw = aa_resize_weights(W, w)
            self.register_buffer("w_t", ww.T.contiguous())
            self.passes.append(("w", float(2 ** (pw - 1)), float(2**pw)))
        if h != H:
            wh, ph = aa_resize_weights(H, h)
            self.register_buffer("h", wh)
            self.passes.append(("h", float(2 ** (ph - 1)), float(2**ph)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return ``x`` ``(B, C, H, W)`` resized to ``(B, C, h, w)``, float64 integers 0..255.

        Args:
            x: images ``(B, C, H, W)`` holding uint8 values, any dtype.
        """
        y = x.to(torch.float64)
        for axis, half, one in self.passes:
            y = y @ self.w_t if axis == "w" else self.h @ y
            y = torch.floor((y + half) / one).clamp(0.0, 255.0)
        return y


class DeployModel(nn.Module):
    """uint8 camera images ``(B, H, W, 3)`` -> canonical ``q (B, 4)``, ``t (B, 3)``.

    The preprocessing of :func:`hgloc.deploy.localize.localize` (rescale to ``image_size`` with
    antialiased bilinear interpolation on uint8, centre crop, normalisation) followed by the
    network stage of the pose estimator (:class:`hgloc.inference.estimator.PoseNetwork`: the
    model and the canonical sign ``w >= 0``), for one fixed input size. ``resize="aten"`` rescales
    with ATen's uint8 op (what localize runs); ``"exact"`` with :class:`ExactAAResize` (the
    same numbers, in operations ONNX runtimes compute exactly).
    """

    def __init__(
        self,
        model: nn.Module,
        input_size,
        image_size: int,
        crop_size,
        mean,
        std,
        *,
        resize: str = "aten",
    ):
        """Build the model of one fixed input size.

        Args:
            model: the checkpoint's pose model (put in eval mode).
            input_size: ``(H, W)`` of the camera images it takes, pixels.
            image_size: the checkpoint's smaller side after rescaling, pixels.
            crop_size: ``(h, w)`` of the checkpoint's centre crop, pixels.
            mean: the training scene's RGB mean (0..1 scale), 3 numbers.
            std: its RGB standard deviation, 3 numbers.
            resize: ``"aten"`` (ATen's uint8 op) or ``"exact"`` (:class:`ExactAAResize`).

        Raises:
            ValueError: another ``resize``.
        """
        super().__init__()
        if resize not in ("aten", "exact"):
            raise ValueError(f"resize must be 'aten' or 'exact', got {resize!r}")

        self.network = PoseNetwork(model.eval())
        self.input_size = tuple(int(v) for v in input_size)
        self.resized = smaller_side_size(*self.input_size, int(image_size))
        augment = EvalTransform(tuple(int(v) for v in crop_size), mean, std)
        self.crop_size = augment.crop_size
        # The corner EvalTransform crops at (kornia's CenterCrop), taken from it, not recomputed.
        src = augment.crop.forward_parameters((1, 3, *self.resized))["src"][0, 0]
        self.corner = (int(src[1]), int(src[0]))  # (y, x)
        self.normalize = augment.normalize
        self.resize = resize
        if resize == "exact" and self.resized != self.input_size:
            self.exact = ExactAAResize(self.input_size, self.resized)

    @property
    def model(self) -> nn.Module:
        """The checkpoint's pose model (inside :attr:`network`)."""
        return self.network.model

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return the camera-to-world poses ``(q (B, 4), t (B, 3))`` float32 of camera images.

        Args:
            image: uint8 RGB images ``(B, H, W, 3)`` at ``input_size``.
        """
        x = image.permute(0, 3, 1, 2).contiguous()
        if self.resized != self.input_size and self.resize == "exact":
            x = self.exact(x)
        elif self.resized != self.input_size:
            x = F.interpolate(
                x, size=self.resized, mode="bilinear", align_corners=False, antialias=True
            )
        y, x0 = self.corner
        h, w = self.crop_size
        x = x[:, :, y : y + h, x0 : x0 + w]
        # from_uint8 computes on x.float(): exact integers either way.
        return self.network(self.normalize.from_uint8(x))


def source_image_size(ckpt: dict, path="checkpoint") -> tuple[tuple[int, int] | None, str]:
    """Return ``((H, W) or None, where it came from)``: the recorded source image size.

    The checkpoint's ``source_image_size``, else its training data's manifest (the folders
    of ``train_config.data``; see the module docstring); None when neither has it.

    Args:
        ckpt: the loaded checkpoint dict.
        path: the checkpoint file, for messages and to find a relative ``data`` of an older
            run.
    """
    if ckpt.get("source_image_size"):
        return tuple(int(v) for v in ckpt["source_image_size"]), f"{path} (source_image_size)"
    scene = ckpt.get("scene")
    folders = _data_folders(ckpt.get("train_config") or {}, path)
    if not (folders and scene):
        return None, "nowhere (the checkpoint names no training data)"
    tried = []
    for folder in folders:
        manifest = folder / scene / "manifest.json"
        try:
            size = json.loads(manifest.read_text())["source_image_size"]
            return (int(size[0]), int(size[1])), str(manifest)
        except (OSError, ValueError, KeyError, TypeError, IndexError):
            tried.append(f"{manifest} (not readable)")
    return None, " and ".join(tried)


def _data_folders(train_config: dict, path) -> list[Path]:
    """Return where a checkpoint's training data may be: as recorded, and for old runs more.

    For a relative record (checkpoints before paths were recorded absolute), also relative
    to where the training ran: the checkpoint's folder less the run's recorded relative
    ``--out``.
    """
    data, out = train_config.get("data"), train_config.get("out")
    if not data:
        return []
    folders = [Path(data)]
    if Path(data).is_absolute() or not out or Path(out).is_absolute():
        return folders
    run, parts = Path(path).resolve().parent, Path(os.path.normpath(out)).parts
    if ".." not in parts and run.parts[-len(parts) :] == parts:
        base = Path(*run.parts[: -len(parts)])
        if (base / data).resolve() != Path(data).resolve():
            folders.append(base / data)
    return folders


def build_deploy_model(
    checkpoint, input_size=None, resize: str = "aten"
) -> tuple[DeployModel, dict, str]:
    """Return ``(DeployModel, checkpoint dict, where the input size came from)``.

    Args:
        checkpoint: the checkpoint file.
        input_size: ``(H, W)`` of the camera images, pixels; None: the recorded source size
            (:func:`source_image_size`).
        resize: the model's resize, ``"aten"`` or ``"exact"`` (:class:`DeployModel`).

    Raises:
        CheckpointError: a bad checkpoint.
        HglocError: no input size recorded and none given, or one ``localize`` would refuse.
    """
    ckpt = load_checkpoint(checkpoint)
    model = model_from_checkpoint(ckpt, checkpoint)
    if input_size is not None:
        size, where = tuple(int(v) for v in input_size), "--input-size"
    else:
        size, where = source_image_size(ckpt, checkpoint)
        if size is None:
            raise HglocError(
                f"{checkpoint}: the source image size of scene {ckpt.get('scene')!r} is not "
                f"recorded (looked in the checkpoint and in {where}); pass --input-size HxW, "
                "the height x width of the camera's images (7-Scenes: 480x640)"
            )
    crop = tuple(int(v) for v in ckpt["crop_size"])
    problem = check_image(size[0], size[1], int(ckpt["image_size"]), crop)
    if problem is not None:
        raise HglocError(
            f"input size {size[0]}x{size[1]} (height x width, from {where}): {problem}"
        )
    deploy = DeployModel(
        model,
        size,
        int(ckpt["image_size"]),
        crop,
        ckpt["stats"]["mean"],
        ckpt["stats"]["std"],
        resize=resize,
    )
    return deploy.eval(), ckpt, where
