"""kornia pipelines and the shard rescale."""

from __future__ import annotations

import pytest
import torch

from hgloc.data.augment import EvalTransform, TrainAugment, resize_smaller_side

MEAN, STD = (0.4, 0.5, 0.6), (0.2, 0.25, 0.3)


def images(b=2, h=256, w=341, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (b, 3, h, w), generator=g, dtype=torch.uint8)


def test_resize_smaller_side():
    assert resize_smaller_side(torch.zeros(3, 480, 640, dtype=torch.uint8)).shape == (3, 256, 341)
    assert resize_smaller_side(torch.zeros(2, 3, 640, 480, dtype=torch.uint8)).shape == (
        2,
        3,
        341,
        256,
    )
    assert resize_smaller_side(torch.zeros(3, 60, 80, dtype=torch.uint8)).shape == (3, 256, 341)
    x = torch.full((3, 480, 640), 77, dtype=torch.uint8)
    out = resize_smaller_side(x)
    assert out.dtype == torch.uint8 and (out == 77).all()
    with pytest.raises(ValueError):
        resize_smaller_side(torch.zeros(3, 10, 10))


@pytest.mark.parametrize("cls", [TrainAugment, EvalTransform])
def test_shapes_dtype_device(cls, device):
    aug = cls((224, 224), MEAN, STD).to(device)
    out = aug(images().to(device))
    assert out.shape == (2, 3, 224, 224) and out.dtype == torch.float32 and out.device == device


@pytest.mark.parametrize("cls", [TrainAugment, EvalTransform])
def test_mean_image_normalises_to_zero(cls):
    value = torch.tensor([102, 128, 153], dtype=torch.uint8)  # x/255 in the mean below
    mean = tuple(float(v) / 255 for v in value)
    x = value.view(1, 3, 1, 1).expand(2, 3, 256, 341).contiguous()
    out = cls((224, 224), mean, STD)(x)
    assert out.abs().max() < 1e-6
    white = cls((224, 224), mean, STD)(torch.full((1, 3, 256, 341), 255, dtype=torch.uint8))
    torch.testing.assert_close(white[0, :, 0, 0], (1 - torch.tensor(mean)) / torch.tensor(STD))


def test_center_crop_is_centred():
    x = images(1, 256, 341)
    out = EvalTransform((224, 224), (0, 0, 0), (1, 1, 1))(x)
    top, left = (256 - 224) // 2, (341 - 224) // 2
    torch.testing.assert_close(out, x[..., top : top + 224, left : left + 224].float() / 255)


def test_random_crop_is_a_crop_and_reproducible():
    x = images(4)
    aug = TrainAugment((224, 224), (0, 0, 0), (1, 1, 1))
    torch.manual_seed(3)
    a = aug(x)
    torch.manual_seed(3)
    b = aug(x)
    torch.manual_seed(4)
    c = aug(x)
    assert torch.equal(a, b) and not torch.equal(a, c)
    # each output is a window of its input
    crop = (a[0] * 255).round().to(torch.uint8)
    windows = x[0].unfold(1, 224, 1).unfold(2, 224, 1)  # (3, 33, 118, 224, 224)
    hits = (windows[:, :, :, 0, 0] == crop[:, 0, 0].view(3, 1, 1)).all(0).nonzero()
    assert any(torch.equal(windows[:, i, j], crop) for i, j in hits.tolist())


def test_jitter_optional_and_seeded():
    x = images(2)
    aug = TrainAugment((224, 224), MEAN, STD, jitter={"brightness": 0.3, "contrast": 0.3})
    torch.manual_seed(0)
    a = aug(x)
    torch.manual_seed(0)
    assert torch.equal(a, aug(x))
    assert TrainAugment((224, 224), MEAN, STD).jitter is None


def test_requires_stats_and_uint8():
    with pytest.raises(ValueError, match="mean and std"):
        TrainAugment((224, 224))
    with pytest.raises(ValueError, match="uint8"):
        EvalTransform((224, 224), MEAN, STD)(torch.zeros(1, 3, 256, 256))


def test_jitter_strength_float_as_the_cli_passes():
    from hgloc.data.augment import TrainAugment as _TA

    aug = _TA((16, 16), (0.5, 0.5, 0.5), (0.2, 0.2, 0.2), jitter=0.2)
    x = torch.randint(0, 256, (2, 3, 20, 20), dtype=torch.uint8)
    torch.manual_seed(0)
    out = aug(x)
    assert out.shape == (2, 3, 16, 16) and torch.isfinite(out).all()
