"""hgloc.reporting.png: plots are saved with hgloc's mark and replace only files that carry it."""

from __future__ import annotations

import pytest
import torch

from hgloc.core.errors import HglocError
from hgloc.reporting import png


def test_pngs_replace_only_their_own(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from torchvision.io import encode_png

    photo = tmp_path / "trajectory.png"
    photo.write_bytes(encode_png(torch.zeros(3, 4, 4, dtype=torch.uint8)).numpy().tobytes())
    assert not png.is_our_png(photo)
    before = photo.read_bytes()
    with pytest.raises(
        HglocError, match="trajectory.png: exists and is not a plot written by hgloc"
    ):
        png.save_png(plt.figure(), photo)
    assert photo.read_bytes() == before
    text = tmp_path / "x.png"
    text.write_text("hello")
    assert not png.is_our_png(text)
    ours = png.save_png(plt.figure(), tmp_path / "ours.png")
    assert png.is_our_png(ours)
    old = tmp_path / "old.png"  # a plot of an older hgloc: matplotlib's own Software chunk
    fig = plt.figure()
    fig.savefig(old, format="png")
    plt.close(fig)
    assert png.is_our_png(old)
