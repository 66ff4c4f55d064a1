"""torchvision ResNet encoders: stage shapes and the three ways to get weights (imagenet, path, None)."""

from __future__ import annotations

import os
from pathlib import Path
from urllib.error import URLError
from urllib.parse import urlparse

import pytest
import torch
from torchvision.models import ResNet34_Weights, resnet34

from hgloc.core.errors import CheckpointError, HglocError
from hgloc.models import build_model
from hgloc.models import encoder as encoder_module
from hgloc.models.encoder import ResNetEncoder, imagenet_cache_path

pytestmark = pytest.mark.filterwarnings("ignore:resnet.. encoder initialised randomly")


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
    enc = ResNetEncoder(weights=None).eval()
    x = torch.randn(2, 3, 224, 224, generator=generator)
    with torch.no_grad():
        stages = enc(x)
    shapes = [tuple(s.shape[1:]) for s in stages]
    assert shapes == [(64, 56, 56), (128, 28, 28), (256, 14, 14), (512, 7, 7)]
    assert enc.out_channels == (64, 128, 256, 512)
    assert not hasattr(enc, "fc") and not hasattr(enc, "avgpool")


def test_random_init_warns():
    with pytest.warns(UserWarning, match="pretrained weights"):
        ResNetEncoder(weights=None)


def test_imagenet_from_torch_home_cache(torch_home, resnet_state):
    file_name = os.path.basename(urlparse(ResNet34_Weights.IMAGENET1K_V1.url).path)
    path = imagenet_cache_path()
    assert path == torch_home / "hub" / "checkpoints" / file_name
    path.parent.mkdir(parents=True)
    torch.save(resnet_state, path)  # torchvision's layout, fc included
    enc = ResNetEncoder(weights="imagenet")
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
    enc = ResNetEncoder(weights=path)
    torch.testing.assert_close(
        enc.layer2[0].downsample[0].weight, resnet_state["layer2.0.downsample.0.weight"]
    )


def test_weights_with_encoder_prefix(tmp_path, generator):
    donor = build_model("hourglasssum-pose", weights=None, head="spp", input_size=(64, 64))
    path = tmp_path / "model.pth"
    torch.save(donor.state_dict(), path)
    enc = ResNetEncoder(weights=str(path))
    torch.testing.assert_close(enc.conv1.weight, donor.encoder.conv1.weight)


def test_weights_nested_in_checkpoint(tmp_path, resnet_state):
    path = tmp_path / "ckpt.pt"
    torch.save({"model": resnet_state, "epoch": 3}, path)
    enc = ResNetEncoder(weights=path)
    torch.testing.assert_close(enc.bn1.weight, resnet_state["bn1.weight"])


def test_mismatched_keys_name_the_file(tmp_path, resnet_state):
    path = tmp_path / "not_resnet34.pth"
    bad = {k: v for k, v in resnet_state.items() if not k.startswith("layer4.")}
    bad["conv1.weight"] = torch.zeros(64, 3, 3, 3)
    torch.save(bad, path)
    with pytest.raises(CheckpointError, match="not_resnet34.pth") as info:
        ResNetEncoder(weights=path)
    assert "missing keys: layer4." in str(info.value)
    assert "shape keys: conv1.weight" in str(info.value)


def test_missing_or_unreadable_file(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        ResNetEncoder(weights=tmp_path / "absent.pth")
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match="garbage.pth"):
        ResNetEncoder(weights=garbage)


@pytest.mark.parametrize(
    "arch, widths", [("resnet18", (64, 128, 256, 512)), ("resnet50", (256, 512, 1024, 2048))]
)
def test_other_depths_give_their_stage_widths(arch, widths, generator):
    enc = ResNetEncoder(arch, weights=None, warn=False).eval()
    with torch.no_grad():
        stages = enc(torch.randn(1, 3, 64, 64, generator=generator))
    assert [s.shape[1] for s in stages] == list(widths) == list(enc.out_channels)
    assert [64 // s.shape[-1] for s in stages] == [4, 8, 16, 32]


def test_imagenet_path_and_message_follow_the_depth(torch_home):
    assert imagenet_cache_path("resnet18").name.startswith("resnet18-")
    with pytest.raises(CheckpointError, match="ImageNet weights for resnet50") as info:
        build_model("hourglass-pose", encoder="resnet50", weights="imagenet")
    assert str(imagenet_cache_path("resnet50")) in str(info.value)


def test_weights_of_another_depth_are_refused_naming_both(tmp_path, resnet_state):
    path = tmp_path / "r34.pth"
    torch.save(resnet_state, path)
    with pytest.raises(CheckpointError, match=r"r34.pth is not a resnet18 state dict"):
        ResNetEncoder("resnet18", weights=path)
