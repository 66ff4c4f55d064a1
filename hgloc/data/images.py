"""Image decoding shared by ``prepare`` and ``localize``: one decoder for colour, one for depth."""

from __future__ import annotations

from typing import TYPE_CHECKING

from hgloc.errors import DataError

if TYPE_CHECKING:
    import numpy as np
    import torch

__all__ = ["decode_color", "decode_depth"]


def _bytes_tensor(data: bytes, name: str):
    import torch

    if not data:
        raise DataError(f"{name}: empty file")
    return torch.frombuffer(bytearray(data), dtype=torch.uint8)


def decode_color(data: bytes, name: str = "image") -> torch.Tensor:
    """Return the RGB image ``(3, H, W)`` uint8 of encoded PNG/JPEG bytes.

    Grey images become RGB; 16-bit colour PNGs are reduced to 8 bits (``v // 257``).

    Raises:
        DataError: naming ``name``, when the bytes are not a decodable image.
    """
    import torch  # imported here: modules importing this one need no torch until they decode
    from torchvision.io import ImageReadMode, decode_image

    try:
        img = decode_image(_bytes_tensor(data, name), mode=ImageReadMode.RGB)
    except RuntimeError as err:
        raise DataError(f"{name}: cannot decode image ({str(err).splitlines()[0]})") from None
    if img.dtype != torch.uint8:  # 16-bit colour PNG
        img = (img.to(torch.int32) // 257).to(torch.uint8)
    return img


def decode_depth(data: bytes, name: str = "depth") -> np.ndarray:
    """Return the depth map ``(H, W)`` uint16 (millimetres; 0 and 65535 invalid) of PNG bytes.

    Raises:
        DataError: naming ``name``, when the bytes are not a single-channel 16-bit PNG.
    """
    import torch
    from torchvision.io import ImageReadMode, decode_png

    try:
        img = decode_png(_bytes_tensor(data, name), mode=ImageReadMode.UNCHANGED)
    except RuntimeError as err:
        raise DataError(f"{name}: cannot decode depth PNG ({str(err).splitlines()[0]})") from None
    if img.shape[0] != 1 or img.dtype != torch.uint16:
        raise DataError(
            f"{name}: depth must be a 1-channel 16-bit PNG, got {img.shape[0]} channel(s) of {img.dtype}"
        )
    return img[0].numpy()
