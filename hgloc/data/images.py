"""Image decoding shared by ``prepare`` and ``localize``: one decoder for colour, one for depth.

:func:`read_image` is localize's reader of an image file: :func:`decode_color` with the
refusals a photo needs (a depth map, an animation) and messages that do not name the file.

Before anything is decoded, the size the file's header claims (:func:`header_size`: PNG
IHDR, JPEG SOF, GIF screen, WebP VP8/VP8L/VP8X) is checked against :data:`MAX_PIXELS`, so
that a few hundred bytes claiming 100000x100000 pixels are refused instead of allocating
30 GB (``docs/security.md``).
"""

from __future__ import annotations

import re
import struct
from pathlib import Path
from typing import TYPE_CHECKING

from hgloc.core.errors import DataError

if TYPE_CHECKING:
    import numpy as np
    import torch

__all__ = [
    "MAX_PIXELS",
    "check_pixels",
    "decode_color",
    "decode_depth",
    "header_size",
    "read_image",
]

#: Most pixels (width x height) an image may claim in its header to be decoded: 50 Mpx, far
#: above any camera frame a dataset holds (Cambridge's are 2 Mpx), far below what would
#: exhaust memory (50 Mpx of RGB is 150 MB).
MAX_PIXELS = 50_000_000

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# torchvision's messages start with the C++ function and source location: drop those.
_CPP_LOCATION = re.compile(r"\b[\w:<>]+, /\S+\.(?:cpp|h):\d+, ")


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """Return ``(width, height)`` of a JPEG's first SOF segment, or None."""
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # standalone markers
            i += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image, start of scan: no frame header before
            return None
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if i + 9 > n:
                return None
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return w, h
        i += 2 + length
    return None


def _webp_size(data: bytes) -> tuple[int, int] | None:
    chunk = data[12:16]
    if chunk == b"VP8X" and len(data) >= 30:
        w = int.from_bytes(data[24:27], "little") + 1
        h = int.from_bytes(data[27:30], "little") + 1
        return w, h
    if chunk == b"VP8L" and len(data) >= 25 and data[20] == 0x2F:
        bits = int.from_bytes(data[21:25], "little")
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if chunk == b"VP8 " and len(data) >= 30 and data[23:26] == b"\x9d\x01\x2a":
        w, h = struct.unpack("<HH", data[26:30])
        return w & 0x3FFF, h & 0x3FFF
    return None


def header_size(data: bytes) -> tuple[int, int] | None:
    """Return ``(width, height)`` as an image's header claims them, without decoding.

    Reads the PNG IHDR chunk, the JPEG frame header (SOF), the GIF logical screen or the
    WebP VP8/VP8L/VP8X header; None when the bytes are none of these (or too short to say).

    Args:
        data: the file's bytes (its first few hundred suffice, the whole file does too).
    """
    if data.startswith(_PNG_SIGNATURE) and len(data) >= 24 and data[12:16] == b"IHDR":
        w, h = struct.unpack(">II", data[16:24])
        return w, h
    if data.startswith(b"\xff\xd8"):
        return _jpeg_size(data)
    if data[:6] in (b"GIF87a", b"GIF89a") and len(data) >= 10:
        w, h = struct.unpack("<HH", data[6:10])
        return w, h
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return _webp_size(data)
    return None


def check_pixels(data: bytes, name: str = "image", limit: int | None = None) -> None:
    """Refuse an image whose header claims more than ``limit`` (:data:`MAX_PIXELS`) pixels.

    Also refuses ISO-BMFF images (AVIF, HEIC), whose size this module does not read. Bytes
    whose header is not recognised pass (the decoder then refuses them).

    Args:
        data: the encoded image's bytes.
        name: what the messages call the image (a path, a frame name).
        limit: the most pixels (width x height) allowed; None for :data:`MAX_PIXELS`.

    Raises:
        DataError: ``NAME: the image header claims WxH pixels (N Mpx), more than the limit``.
    """
    limit = MAX_PIXELS if limit is None else limit
    if data[4:8] == b"ftyp":
        raise DataError(
            f"{name}: an AVIF/HEIC (ISO-BMFF) image: only PNG, JPEG, GIF and WebP are read"
        )
    size = header_size(data)
    if size is None:
        return  # not an image format the decoder reads either: it says so
    w, h = size
    if w * h > limit:
        raise DataError(
            f"{name}: the image header claims {w}x{h} pixels ({w * h / 1e6:.4g} Mpx), more "
            f"than the limit of {limit / 1e6:g} Mpx (hgloc.data.images.MAX_PIXELS): refusing "
            "to decode it"
        )


def _bytes_tensor(data: bytes, name: str):
    import torch

    if not data:
        raise DataError(f"{name}: empty file")
    return torch.frombuffer(bytearray(data), dtype=torch.uint8)


def decode_color(data: bytes, name: str = "image") -> torch.Tensor:
    """Return the RGB image ``(3, H, W)`` uint8 of encoded PNG/JPEG bytes.

    Grey images become RGB; 16-bit colour PNGs are reduced to 8 bits (``v // 257``).

    Args:
        data: the encoded image's bytes (the whole file).
        name: what the error messages call the image (a path, a frame name).

    Raises:
        DataError: naming ``name``, when the bytes are not a decodable image, or their
            header claims more than :data:`MAX_PIXELS` pixels (checked before decoding).
    """
    import torch  # imported here: modules importing this one need no torch until they decode
    from torchvision.io import ImageReadMode, decode_image

    check_pixels(data, name)
    try:
        img = decode_image(_bytes_tensor(data, name), mode=ImageReadMode.RGB)
    except RuntimeError as err:
        raise DataError(f"{name}: cannot decode image ({str(err).splitlines()[0]})") from None
    if img.dtype != torch.uint8:  # 16-bit colour PNG
        img = (img.to(torch.int32) // 257).to(torch.uint8)
    return img


def decode_depth(data: bytes, name: str = "depth") -> np.ndarray:
    """Return the depth map ``(H, W)`` uint16 (millimetres; 0 and 65535 invalid) of PNG bytes.

    Args:
        data: the PNG file's bytes.
        name: what the error messages call the depth map (a path, a frame name).

    Raises:
        DataError: naming ``name``, when the bytes are not a single-channel 16-bit PNG.
    """
    import torch
    from torchvision.io import ImageReadMode, decode_png

    check_pixels(data, name)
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

    Args:
        path: the image file (``str`` or ``Path``): PNG, JPEG, GIF or WebP.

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
