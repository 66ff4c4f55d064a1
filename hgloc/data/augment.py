"""Image preprocessing: the shard rescale and kornia pipelines applied to whole batches.

Randomness: kornia draws its augmentation parameters from the **global** torch RNG of the
batch's device (seeded on every device by ``torch.manual_seed``), so ``torch.manual_seed(s)``
before a run makes :class:`TrainAugment` reproducible; a separate ``torch.Generator``
cannot be passed to it.
"""

from __future__ import annotations

from collections.abc import Sequence

import kornia.augmentation as K
import torch
import torchvision.transforms.v2.functional as TF
from torch import nn

from hgloc.paper import CROP_SIZE, IMAGE_SIZE

__all__ = [
    "DEFAULT_IMAGE_SIZE",
    "EvalTransform",
    "TrainAugment",
    "resize_smaller_side",
    "smaller_side_size",
]

#: The smaller image side after rescaling (``prepare --image-size``), as in the paper (then
#: cropped to 224).
DEFAULT_IMAGE_SIZE = IMAGE_SIZE


def smaller_side_size(height: int, width: int, size: int = DEFAULT_IMAGE_SIZE) -> tuple[int, int]:
    """Return ``(h, w)`` with the smaller side ``size`` and the aspect kept (640x480 -> 341x256).

    The longer side is truncated, as ``torchvision.transforms.Resize(size)`` does.

    Args:
        height: the image's height in pixels.
        width: the image's width in pixels.
        size: the smaller side of the result in pixels (default: the paper's 256).
    """
    if height <= width:
        return size, int(size * width / height)
    return int(size * height / width), size


def resize_smaller_side(images_u8: torch.Tensor, size: int = DEFAULT_IMAGE_SIZE) -> torch.Tensor:
    """Return images rescaled so that their smaller side is ``size``, antialiased bilinear.

    The one rescale used both to build shards and for single-image inference.

    Args:
        images_u8: uint8 images ``(*, 3, H, W)`` (or ``(3, H, W)``) on any device.
        size: the smaller side of the result.

    Returns:
        uint8 ``(*, 3, h, w)`` with ``min(h, w) == size`` (unchanged when already that size).
    """
    if images_u8.dtype != torch.uint8 or images_u8.ndim < 3:
        raise ValueError(
            f"images must be uint8 (*, 3, H, W), got {images_u8.dtype} {tuple(images_u8.shape)}"
        )
    h, w = smaller_side_size(*images_u8.shape[-2:], size)
    if (h, w) == tuple(images_u8.shape[-2:]):
        return images_u8
    return TF.resize(images_u8, [h, w], interpolation=TF.InterpolationMode.BILINEAR, antialias=True)


class _Normalize(nn.Module):
    """Normalisation with ``mean``/``std`` (0..1 scale), from uint8 in one fused pass."""

    def __init__(self, mean: Sequence[float] | None, std: Sequence[float] | None):
        super().__init__()
        if mean is None or std is None:
            raise ValueError("mean and std are required: pass the scene's (ShardDataset.mean/.std)")
        mean_t = torch.as_tensor(mean, dtype=torch.float64)
        std_t = torch.as_tensor(std, dtype=torch.float64)
        if mean_t.shape != (3,) or std_t.shape != (3,) or bool((std_t <= 0).any()):
            raise ValueError(f"mean and std must be 3 values with std > 0, got {mean}, {std}")
        self.register_buffer("mean", mean_t.float().view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", std_t.float().view(1, 3, 1, 1), persistent=False)
        # (x / 255 - mean) / std == x * scale + bias, one pass over the batch
        self.register_buffer(
            "scale", (1 / (255 * std_t)).float().view(1, 3, 1, 1), persistent=False
        )
        self.register_buffer("bias", (-mean_t / std_t).float().view(1, 3, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalise float images on the 0..1 scale."""
        return (x - self.mean) / self.std

    def from_uint8(self, x_u8: torch.Tensor) -> torch.Tensor:
        """Normalise uint8 images (0..255) to float32."""
        return torch.addcmul(self.bias, x_u8.float(), self.scale)


def _crop_u8(images_u8: torch.Tensor, crop: nn.Module, size: tuple[int, int]) -> torch.Tensor:
    """Return ``images_u8`` cropped where the kornia crop module ``crop`` samples its boxes.

    The boxes come from kornia (and its use of the global torch RNG); the crop itself is done
    by slicing the uint8 batch, so only the cropped pixels are converted to float.
    """
    h, w = size
    H, W = images_u8.shape[-2:]
    if h > H or w > W:
        raise ValueError(f"crop {h}x{w} is larger than the images ({H}x{W})")
    corners = crop.forward_parameters(images_u8.shape)["src"][:, 0].long().tolist()
    return torch.stack([img[:, y : y + h, x : x + w] for img, (x, y) in zip(images_u8, corners)])


def _check_batch(images_u8: torch.Tensor) -> None:
    if images_u8.dtype != torch.uint8 or images_u8.ndim != 4 or images_u8.shape[1] != 3:
        raise ValueError(
            f"expected a uint8 batch (B, 3, H, W), got {images_u8.dtype} {tuple(images_u8.shape)}"
        )


class _CropNormalize(nn.Module):
    """What both pipelines hold: a kornia crop of ``crop_size`` and the scene's normalisation."""

    def __init__(self, crop_cls, crop_size, mean, std):
        super().__init__()
        self.crop_size = tuple(crop_size)
        self.crop = crop_cls(self.crop_size)
        self.normalize = _Normalize(mean, std)


class TrainAugment(_CropNormalize):
    """Training pipeline: random crop, optional colour jitter, normalisation with scene stats.

    Crop boxes are sampled by ``kornia.augmentation.RandomCrop`` and applied by slicing the
    uint8 batch before conversion to float. The paper uses random 224x224 crops of the
    256-rescaled images and no colour augmentation, hence ``jitter=None`` by default.

    Input uint8 ``(B, 3, H, W)`` on any device; output float32 ``(B, 3, h, w)`` there.
    """

    def __init__(
        self,
        crop_size: tuple[int, int] = (CROP_SIZE, CROP_SIZE),
        mean: Sequence[float] | None = None,
        std: Sequence[float] | None = None,
        jitter: float | dict | Sequence[float] | None = None,
    ):
        """Build the pipeline.

        Args:
            crop_size: ``(h, w)`` of the crops in pixels.
            mean: per-channel (RGB) means on the 0..1 scale (the manifest's); required.
            std: per-channel (RGB) standard deviations on the 0..1 scale (the manifest's),
                all > 0; required.
            jitter: ``None`` (off); a float ``x`` (brightness, contrast and saturation ``x``,
                hue 0: what ``hgloc train --jitter x`` passes); or kornia ``ColorJitter``
                arguments: a dict such as ``{"brightness": 0.2, "contrast": 0.2}`` or a tuple
                ``(b, c, s, h)``.

        Raises:
            ValueError: ``mean`` or ``std`` missing, not 3 values, or a ``std`` not > 0.
        """
        super().__init__(K.RandomCrop, crop_size, mean, std)
        if jitter is None:
            self.jitter = None
        elif isinstance(jitter, (int, float)):
            # One strength for brightness, contrast and saturation (hue untouched): --jitter X.
            self.jitter = K.ColorJitter(float(jitter), float(jitter), float(jitter), 0.0, p=1.0)
        elif isinstance(jitter, dict):
            self.jitter = K.ColorJitter(**{"p": 1.0, **jitter})
        else:
            self.jitter = K.ColorJitter(*jitter, p=1.0)

    def forward(self, images_u8: torch.Tensor) -> torch.Tensor:
        """Return the batch randomly cropped, jittered (if on) and normalised.

        Args:
            images_u8: uint8 images ``(B, 3, H, W)``, at least the crop size, on any device.

        Returns:
            float32 ``(B, 3, h, w)`` on the batch's device, one crop box drawn per image.

        Raises:
            ValueError: ``images_u8`` is not a uint8 ``(B, 3, H, W)`` batch, or is smaller
                than the crop.
        """
        _check_batch(images_u8)
        x_u8 = _crop_u8(images_u8, self.crop, self.crop_size)
        if self.jitter is None:
            return self.normalize.from_uint8(x_u8)
        return self.normalize(self.jitter(x_u8.float().div_(255)))


class EvalTransform(_CropNormalize):
    """Evaluation preprocessing (no augmentation): centre crop and normalisation with scene stats.

    The crop's top-left corner is ``((H - h) // 2, (W - w) // 2)`` (kornia's ``CenterCrop``).
    Input uint8 ``(B, 3, H, W)`` on any device; output float32 ``(B, 3, h, w)`` there.
    """

    def __init__(self, crop_size: tuple[int, int] = (CROP_SIZE, CROP_SIZE), mean=None, std=None):
        """Build the transform.

        Args:
            crop_size: ``(h, w)`` of the centre crop in pixels.
            mean: per-channel (RGB) means on the 0..1 scale (the manifest's); required.
            std: per-channel (RGB) standard deviations on the 0..1 scale (the manifest's),
                all > 0; required.

        Raises:
            ValueError: ``mean`` or ``std`` missing, not 3 values, or a ``std`` not > 0.
        """
        super().__init__(K.CenterCrop, crop_size, mean, std)

    def forward(self, images_u8: torch.Tensor) -> torch.Tensor:
        """Return the batch centre-cropped and normalised.

        Args:
            images_u8: uint8 images ``(B, 3, H, W)``, at least the crop size, on any device.

        Returns:
            float32 ``(B, 3, h, w)`` on the batch's device.

        Raises:
            ValueError: ``images_u8`` is not a uint8 ``(B, 3, H, W)`` batch, or is smaller
                than the crop.
        """
        _check_batch(images_u8)
        return self.normalize.from_uint8(_crop_u8(images_u8, self.crop, self.crop_size))
