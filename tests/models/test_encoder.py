"""ResNet34 encoder: stage shapes and the three ways to get weights (imagenet, path, None)."""

from __future__ import annotations

import os
from pathlib import Path
from urllib.error import URLError
from urllib.parse import urlparse

import pytest
import torch
from torchvision.models import ResNet34_Weights, resnet34

from hgloc.errors import CheckpointError, HglocError
from hgloc.models import build_model
from hgloc.models import encoder as encoder_module
from hgloc.models.encoder import ResNet34Encoder, imagenet_cache_path

pytestmark = pytest.mark.filterwarnings("ignore:ResNet34 encoder initialised randomly")


def _offline(*args, **kwargs):
    raise URLError("no network in tests")


@pytest.fixture
def torch_home(tmp_path, monkeypatch) -> Path:
    """An empty TORCH_HOME, with downloads failing as they do offline."""
    home = tmp_path / "torch_home"
    monkeypatch.setenv("TORCH_HOME", str(home))
    monkeypatch.setattr(encoder_module, "_download_imagenet_state_dict", _offline)
    return home


@pytest.fixture(scope="module")
def resnet_state() -> dict[str, torch.Tensor]:
    torch.manual_seed(0)
    return resnet34(weights=None).state_dict()


def test_stage_shapes_224(generator):
    enc = ResNet34Encoder(weights=None).eval()
    x = torch.randn(2, 3, 224, 224, generator=generator)
    with torch.no_grad():
        stages = enc(x)
    shapes = [tuple(s.shape[1:]) for s in stages]
    assert shapes == [(64, 56, 56), (128, 28, 28), (256, 14, 14), (512, 7, 7)]
    assert enc.out_channels == (64, 128, 256, 512)
    assert not hasattr(enc, "fc") and not hasattr(enc, "avgpool")


def test_random_init_warns():
    with pytest.warns(UserWarning, match="pretrained weights"):
        ResNet34Encoder(weights=None)


def test_imagenet_from_torch_home_cache(torch_home, resnet_state):
    file_name = os.path.basename(urlparse(ResNet34_Weights.IMAGENET1K_V1.url).path)
    path = imagenet_cache_path()
    assert path == torch_home / "hub" / "checkpoints" / file_name
    path.parent.mkdir(parents=True)
    torch.save(resnet_state, path)  # torchvision's layout, fc included
    enc = ResNet34Encoder(weights="imagenet")
    torch.testing.assert_close(enc.conv1.weight, resnet_state["conv1.weight"])
    torch.testing.assert_close(
        enc.layer4[2].bn2.running_var, resnet_state["layer4.2.bn2.running_var"]
    )


def test_imagenet_missing_offline_error(torch_home):
    with pytest.raises(CheckpointError) as info:
        build_model("resnet34-pose", weights="imagenet")
    message = str(info.value)
    assert str(imagenet_cache_path()) in message
    assert "weights=<path" in message and "weights=None" in message
    assert "TORCH_HOME" in message
    assert isinstance(info.value, HglocError)


def test_weights_from_plain_state_dict_path(tmp_path, resnet_state):
    path = tmp_path / "resnet34.pth"
    torch.save(resnet_state, path)
    enc = ResNet34Encoder(weights=path)
    torch.testing.assert_close(
        enc.layer2[0].downsample[0].weight, resnet_state["layer2.0.downsample.0.weight"]
    )


def test_weights_with_encoder_prefix(tmp_path, generator):
    donor = build_model("hourglasssum-pose", weights=None, head="spp", input_size=(64, 64))
    path = tmp_path / "model.pth"
    torch.save(donor.state_dict(), path)
    enc = ResNet34Encoder(weights=str(path))
    torch.testing.assert_close(enc.conv1.weight, donor.encoder.conv1.weight)


def test_weights_nested_in_checkpoint(tmp_path, resnet_state):
    path = tmp_path / "ckpt.pt"
    torch.save({"model": resnet_state, "epoch": 3}, path)
    enc = ResNet34Encoder(weights=path)
    torch.testing.assert_close(enc.bn1.weight, resnet_state["bn1.weight"])


def test_mismatched_keys_name_the_file(tmp_path, resnet_state):
    path = tmp_path / "not_resnet34.pth"
    bad = {k: v for k, v in resnet_state.items() if not k.startswith("layer4.")}
    bad["conv1.weight"] = torch.zeros(64, 3, 3, 3)
    torch.save(bad, path)
    with pytest.raises(CheckpointError, match="not_resnet34.pth") as info:
        ResNet34Encoder(weights=path)
    assert "missing keys: layer4." in str(info.value)
    assert "shape keys: conv1.weight" in str(info.value)


def test_missing_or_unreadable_file(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        ResNet34Encoder(weights=tmp_path / "absent.pth")
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match="garbage.pth"):
        ResNet34Encoder(weights=garbage)
