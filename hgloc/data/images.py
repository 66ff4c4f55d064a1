"""Image decoding shared by ``prepare`` and ``localize``: one decoder for colour, one for depth.

:func:`read_image` is localize's reader of an image file: :func:`decode_color` with the
refusals a photo needs (a depth map, an animation) and messages that do not name the file.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

from hgloc.errors import DataError

if TYPE_CHECKING:
    import numpy as np
    import torch

__all__ = ["decode_color", "decode_depth", "read_image"]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# torchvision's messages start with the C++ function and source location: drop those.
_CPP_LOCATION = re.compile(r"\b[\w:<>]+, /\S+\.(?:cpp|h):\d+, ")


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


def _png_depth_and_colour(data: bytes) -> tuple[int, int] | None:
    """Return ``(bit depth, colour type)`` from a PNG's IHDR chunk, or None if not a PNG."""
    if len(data) < 26 or not data.startswith(_PNG_SIGNATURE) or data[12:16] != b"IHDR":
        return None
    return data[24], data[25]


def read_image(path) -> torch.Tensor:
    """Return the RGB image ``(3, H, W)`` uint8 of the file at ``path``.

    Raises:
        DataError: with a message (not naming the file) saying why it cannot be read:
            a directory, missing, unreadable, empty, not a decodable image, a depth map,
            an animation.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except IsADirectoryError:
        raise DataError("is a directory") from None
    except FileNotFoundError:
        raise DataError("no such file") from None
    except PermissionError:
        raise DataError("cannot read: permission denied") from None
    except OSError as err:
        raise DataError(f"cannot read: {err.strerror or err}") from None
    if not data:
        raise DataError("empty file")
    png = _png_depth_and_colour(data)
    if png is not None and png[0] == 16 and png[1] in (0, 4):  # grey or grey + alpha
        raise DataError(
            "not an 8-bit colour image: a 16-bit single-channel PNG (a depth map?); "
            "colour images (8- or 16-bit) are accepted"
        )
    name = str(path)
    try:
        rgb = decode_color(data, name)
    except DataError as err:
        msg = str(err).removeprefix(f"{name}: ")
        raise DataError(_CPP_LOCATION.sub("", msg)) from None
    except Exception as err:  # torchvision raises a variety of types
        raise DataError(f"cannot decode image ({type(err).__name__}: {err})") from None
    if rgb.ndim != 3:  # an animated GIF decodes to (frames, 3, H, W)
        raise DataError(f"an animation of {rgb.shape[0]} frames, not a single image")
    return rgb
