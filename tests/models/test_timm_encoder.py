"""``timm:NAME`` encoders: stages at strides 4-32, weights never downloaded, clear refusals."""

from __future__ import annotations

import builtins

import pytest
import torch

from hgloc.core.errors import CheckpointError, HglocError
from hgloc.models import build_encoder, build_model
from hgloc.models.timm_encoder import TimmEncoder, _stage_indices

timm = pytest.importorskip("timm")

pytestmark = pytest.mark.filterwarnings("ignore:.*encoder initialised randomly")


@pytest.fixture
def empty_caches(tmp_path, monkeypatch):
    """Empty Hugging Face and torch.hub caches, and no network: nothing may be fetched."""
    import huggingface_hub.constants as hf_constants

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.setattr(hf_constants, "HF_HUB_CACHE", str(tmp_path / "hf"))

    def no_download(*args, **kwargs):
        raise AssertionError("a download was attempted")

    monkeypatch.setattr(timm.models._builder, "load_state_dict_from_hf", no_download)
    monkeypatch.setattr(timm.models._builder, "load_state_dict_from_url", no_download)
    return tmp_path


def test_stages_follow_timms_feature_info(generator):
    enc = build_encoder("timm:test_resnet", weights=None, warn=False).eval()
    assert enc.out_channels == (
        32,
        48,
        192,
        96,
    )  # timm's feature_info.channels(), stride 2 left out
    with torch.no_grad():
        stages = enc(torch.randn(1, 3, 64, 64, generator=generator))
    assert [tuple(s.shape[1:]) for s in stages] == [
        (32, 16, 16),
        (48, 8, 8),
        (192, 4, 4),
        (96, 2, 2),
    ]


def test_the_last_map_of_each_stride_is_taken_and_a_missing_stride_is_named():
    assert _stage_indices("x", [2, 4, 4, 8, 16, 32]) == (2, 3, 4, 5)
    with pytest.raises(ValueError, match=r"timm:vit has feature maps at strides \[16, 16\]"):
        _stage_indices("vit", [16, 16])


def test_imagenet_weights_are_never_downloaded(empty_caches):
    with pytest.raises(CheckpointError, match="not in the Hugging Face or torch.hub cache") as info:
        TimmEncoder("resnet18", weights="imagenet")
    assert "--encoder-weights FILE" in str(info.value) and "none" in str(info.value)


def test_imagenet_weights_from_the_hugging_face_cache(empty_caches):
    cfg = timm.models.get_pretrained_cfg("test_resnet")
    assert cfg.hf_hub_id  # the Hugging Face cache's layout: refs/main -> snapshots/<commit>/
    donor = timm.create_model("test_resnet", pretrained=False)
    repo = empty_caches / "hf" / ("models--" + cfg.hf_hub_id.replace("/", "--"))
    (repo / "snapshots" / "abc").mkdir(parents=True)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text("abc")
    torch.save(donor.state_dict(), repo / "snapshots" / "abc" / "pytorch_model.bin")
    enc = TimmEncoder("test_resnet", weights="imagenet")
    torch.testing.assert_close(enc.body.conv1[0].weight, donor.conv1[0].weight)


def test_weights_from_a_file_and_a_bad_file(tmp_path):
    donor = timm.create_model("test_resnet", pretrained=False)
    path = tmp_path / "test_resnet.pth"
    torch.save(donor.state_dict(), path)
    enc = TimmEncoder("test_resnet", weights=path)
    torch.testing.assert_close(enc.body.conv1[0].weight, donor.conv1[0].weight)
    other = tmp_path / "resnet18.pth"
    torch.save(timm.create_model("resnet18", pretrained=False).state_dict(), other)
    with pytest.raises(CheckpointError, match="resnet18.pth do not fit timm:test_resnet"):
        TimmEncoder("test_resnet", weights=other)
    with pytest.raises(CheckpointError, match="absent.pth does not exist"):
        TimmEncoder("test_resnet", weights=tmp_path / "absent.pth")


def test_unknown_timm_model_is_a_usage_error():
    with pytest.raises(ValueError, match="timm has no model 'no_such_net'"):
        build_model("hourglasssum-pose", weights=None, encoder="timm:no_such_net")


def test_without_timm_the_message_names_the_extra(monkeypatch):
    real_import = builtins.__import__

    def no_timm(name, *args, **kwargs):
        if name == "timm" or name.startswith("timm."):
            raise ImportError("No module named 'timm'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_timm)
    with pytest.raises(HglocError, match=r"pip install 'hgloc\[timm\]'"):
        TimmEncoder("resnet18", weights=None)
