"""hgloc.deploy.model: the network with localize's preprocessing inside, before any serialisation.

The exported files are tested in tests/deploy/test_export.py.
"""

from __future__ import annotations

import json

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from hgloc.deploy.model import DeployModel, ExactAAResize, aa_resize_weights, source_image_size

MEAN, STD = [0.5, 0.45, 0.4], [0.25, 0.25, 0.25]


class _Probe(nn.Module):
    """A 'model' whose pose is a function of the crop it gets (q with a negative w)."""

    def forward(self, x):
        m = x.mean(dim=(2, 3))
        return torch.cat([-1.0 - m[:, :1].abs(), m], dim=1), x[:, :, 0, 0]


def _images(size, batch=3):
    g = torch.Generator().manual_seed(0)
    return torch.randint(0, 256, (batch, *size, 3), dtype=torch.uint8, generator=g)


@pytest.mark.parametrize("size", [(48, 64), (40, 40)])
def test_preprocessing_is_localizes_and_both_resizes_agree(size):
    from hgloc.data.augment import EvalTransform, resize_smaller_side

    x = _images(size)
    aten = DeployModel(_Probe(), size, 32, (32, 32), MEAN, STD)
    exact = DeployModel(_Probe(), size, 32, (32, 32), MEAN, STD, resize="exact")
    with torch.no_grad():
        q, t = aten(x)
        q_exact, t_exact = exact(x)
        augment = EvalTransform((32, 32), MEAN, STD)
        crops = augment(resize_smaller_side(x.permute(0, 3, 1, 2), 32))
        q_ref, t_ref = _Probe()(crops)
    assert torch.allclose(t, t_ref, atol=1e-5) and torch.allclose(t_exact, t, atol=1e-6)
    q_ref = -q_ref / q_ref.norm(dim=-1, keepdim=True)  # the canonical sign: w >= 0
    assert torch.allclose(q, q_ref, atol=1e-6) and torch.allclose(q_exact, q, atol=1e-6)
    assert bool((q[:, 0] >= 0).all())


def test_resize_is_keyword_only_and_checked():
    with pytest.raises(TypeError):
        DeployModel(_Probe(), (48, 64), 32, (32, 32), MEAN, STD, "exact")
    with pytest.raises(ValueError, match="resize must be 'aten' or 'exact'"):
        DeployModel(_Probe(), (48, 64), 32, (32, 32), MEAN, STD, resize="pil")


def test_source_image_size_sources(tmp_path):
    assert source_image_size({"source_image_size": [480, 640]}, "m.pt") == (
        (480, 640),
        "m.pt (source_image_size)",
    )
    (tmp_path / "chess").mkdir()
    manifest = tmp_path / "chess" / "manifest.json"
    manifest.write_text(json.dumps({"source_image_size": [240, 320]}))
    ckpt = {"train_config": {"data": str(tmp_path)}, "scene": "chess"}
    assert source_image_size(ckpt) == ((240, 320), str(manifest))
    manifest.write_text("{}")
    assert source_image_size(ckpt) == (None, f"{manifest} (not readable)")
    assert source_image_size({})[0] is None


def test_an_old_checkpoint_with_relative_paths_finds_its_manifest_from_elsewhere(
    tmp_path, monkeypatch
):
    # A run of `make demo` before paths were recorded absolute: trained in tmp_path.
    (tmp_path / "cache" / "data" / "room").mkdir(parents=True)
    manifest = tmp_path / "cache" / "data" / "room" / "manifest.json"
    manifest.write_text(json.dumps({"source_image_size": [120, 160]}))
    (tmp_path / "cache" / "run").mkdir()
    (tmp_path / "elsewhere").mkdir()
    ckpt = {"train_config": {"data": "cache/data", "out": "./cache/run"}, "scene": "room"}
    monkeypatch.chdir(tmp_path / "elsewhere")
    path = "../cache/run/final.pt"
    assert source_image_size(ckpt, path) == ((120, 160), str(manifest))
    manifest.unlink()
    size, where = source_image_size(ckpt, path)
    assert size is None
    assert where == f"cache/data/room/manifest.json (not readable) and {manifest} (not readable)"
    # Not under its recorded --out: only the recorded path is tried.
    assert source_image_size(ckpt, "final.pt") == (
        None,
        "cache/data/room/manifest.json (not readable)",
    )


@pytest.mark.parametrize(
    "src, dst",
    [
        ((48, 64), (32, 42)),
        ((480, 640), (40, 53)),
        ((480, 640), (256, 341)),
        ((240, 320), (256, 341)),
        ((64, 48), (42, 32)),
        ((33, 57), (32, 55)),
    ],
)
def test_exact_resize_is_torch_uint8_bit_for_bit(src, dst):
    g = torch.Generator().manual_seed(src[0] * 1000 + dst[1])
    x = torch.randint(0, 256, (2, 3, *src), dtype=torch.uint8, generator=g)
    ref = F.interpolate(x, size=dst, mode="bilinear", align_corners=False, antialias=True)
    assert torch.equal(ExactAAResize(src, dst)(x), ref.double())
    weights, precision = aa_resize_weights(src[1], dst[1])
    assert weights.shape == (dst[1], src[1]) and 8 <= precision <= 22
    assert float(weights.max()) < 2**15
