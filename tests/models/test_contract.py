"""The contract every registered encoder and every preset/head keeps (timm's test_models habit).

Parametrised over the registries themselves: an encoder or head registered tomorrow is tested
here without a new test file. Each case checks a forward pass (shapes, unit quaternions, no
NaN), a backward pass (every parameter gets a finite gradient), ``torch.export`` and a
checkpoint round trip (same outputs from the rebuilt model).
"""

from __future__ import annotations

import importlib.util

import pytest
import torch

from hgloc.checkpoint import atomic_save, load_checkpoint, make_checkpoint, model_from_checkpoint
from hgloc.models import ENCODERS, HEADS, PRESETS, build_model
from hgloc.models.encoders import ENCODER_FAMILIES
from tests.models.tiny_encoder import TINY

pytestmark = pytest.mark.filterwarnings("ignore:.*encoder initialised randomly")

SIZE = (32, 32)  # the smallest the four strides allow: stage 4 is 1x1
#: One concrete member of each encoder family; a new family fails until it is given one.
FAMILY_SAMPLES = {"timm": "timm:test_resnet"}
#: Families whose package is an optional extra: skipped where it is not installed.
FAMILY_PACKAGES = {"timm": "timm"}


def _encoders() -> list:
    cases = [pytest.param(name, id=name) for name in ENCODERS]
    for prefix in ENCODER_FAMILIES:
        sample = FAMILY_SAMPLES.get(prefix, f"{prefix}:?")
        missing = importlib.util.find_spec(FAMILY_PACKAGES.get(prefix, prefix)) is None
        mark = pytest.mark.skipif(missing, reason=f"{prefix} not installed")
        cases.append(pytest.param(sample, id=sample, marks=mark))
    return cases


def _presets() -> list:
    cases = []
    for name, preset in PRESETS.items():
        heads = HEADS if "head" in preset.defaults else (None,)
        for head in heads:
            options = {} if head is None else {"head": head}
            cases.append(pytest.param(name, options, id=f"{name}-{head or 'own'}"))
    return cases


def _model(preset: str, encoder: str, **options):
    torch.manual_seed(0)
    return build_model(preset, weights=None, encoder=encoder, input_size=SIZE, hidden=16, **options)


def _check_contract(model, tmp_path) -> None:
    x = torch.randn(3, 3, *SIZE, generator=torch.Generator().manual_seed(1))
    model.train()
    q, t = model(x)
    assert q.shape == (3, 4) and t.shape == (3, 3)
    (q.square().sum() + t.square().sum()).backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
    model.eval()
    with torch.no_grad():
        q, t = model(x)
    assert torch.isfinite(q).all() and torch.isfinite(t).all()
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(3))
    assert (q[:, 0] >= 0).all()
    program = torch.export.export(model, (x,), strict=False)
    q_e, t_e = program.module()(x)
    torch.testing.assert_close((q_e, t_e), (q, t))
    path = atomic_save(
        make_checkpoint(
            model,
            stats={"mean": [0.5] * 3, "std": [0.25] * 3},
            crop_size=SIZE,
            scene="contract",
            epoch=1,
            image_size=SIZE[0],
        ),
        tmp_path / "model.pt",
    )
    twin = model_from_checkpoint(load_checkpoint(path), path)
    assert twin.config == model.config
    with torch.no_grad():
        torch.testing.assert_close(twin(x), (q, t))


@pytest.mark.parametrize("encoder", _encoders())
def test_every_encoder_keeps_the_contract(encoder, tmp_path):
    model = _model("hourglasssum-pose", encoder, head="spp", spp_levels=(1, 2))
    stages = model.encoder(torch.zeros(2, 3, *SIZE))
    assert [s.shape[1] for s in stages] == list(model.encoder.out_channels)
    assert [SIZE[0] // s.shape[-1] for s in stages] == [4, 8, 16, 32]
    assert model.config["encoder"] == encoder
    _check_contract(model, tmp_path)


@pytest.mark.parametrize("preset, options", _presets())
def test_every_preset_and_head_keeps_the_contract(preset, options, tmp_path):
    _check_contract(_model(preset, TINY, **options), tmp_path)


def test_every_family_has_a_sample():
    assert set(ENCODER_FAMILIES) <= set(FAMILY_SAMPLES)
