"""hgloc.data.images.read_image: localize's reader, its refusals and messages without the file name."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from hgloc.core.errors import DataError
from hgloc.data.images import read_image

PIL = pytest.importorskip("PIL.Image")


def _save(path, image, **kwargs):
    buf = io.BytesIO()
    image.save(buf, **kwargs)
    path.write_bytes(buf.getvalue())
    return path


def test_reads_rgb_and_grey_as_rgb(tmp_path):
    rgb = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    img = read_image(_save(tmp_path / "a.png", PIL.fromarray(rgb), format="PNG"))
    assert img.dtype == torch.uint8 and torch.equal(img, torch.from_numpy(rgb).permute(2, 0, 1))
    grey = read_image(_save(tmp_path / "g.png", PIL.fromarray(rgb[..., 0]), format="PNG"))
    assert grey.shape == (3, 4, 5) and torch.equal(grey[0], grey[2])


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda p: p.mkdir(), "is a directory"),
        (lambda p: None, "no such file"),
        (lambda p: p.write_bytes(b""), "empty file"),
        (lambda p: p.write_text("not an image\n"), "cannot decode image"),
        (
            lambda p: _save(p, PIL.fromarray(np.full((4, 5), 700, np.uint16)), format="PNG"),
            "a 16-bit single-channel PNG (a depth map?)",
        ),
        (
            lambda p: _save(
                p,
                PIL.new("RGB", (4, 4), "red"),
                format="GIF",
                save_all=True,
                append_images=[PIL.new("RGB", (4, 4), "blue")],
            ),
            "an animation of 2 frames",
        ),
    ],
    ids=["folder", "missing", "empty", "text", "depth", "animation"],
)
def test_refusals_do_not_name_the_file(tmp_path, make, message):
    path = tmp_path / "frame.png"
    make(path)
    with pytest.raises(DataError) as err:
        read_image(path)
    assert message in str(err.value)
    assert "frame.png" not in str(err.value) and ".cpp" not in str(err.value)
