"""Registry and assembled models: every preset's smoke test, options, configs, outputs."""

from __future__ import annotations

import json

import pytest
import torch

from hgloc.models import (
    PRESETS,
    Preset,
    build_model,
    count_parameters,
    describe_presets,
    list_presets,
    model_from_config,
    register_preset,
)
from hgloc.models import encoder as encoder_module

pytestmark = pytest.mark.filterwarnings("ignore:.*encoder initialised randomly")

SMALL = (64, 64)


def _small(name: str = "hourglass-pose", **options) -> torch.nn.Module:
    torch.manual_seed(0)
    return build_model(name, weights=None, input_size=SMALL, **options)


@pytest.mark.parametrize("name", list_presets())
def test_every_preset_smoke(name, generator):
    model = _small(name)
    x = torch.randn(2, 3, *SMALL, generator=generator)
    for training in (True, False):
        model.train(training)
        with torch.no_grad():
            q, t = model(x)
        assert q.shape == (2, 4) and t.shape == (2, 3)
        assert torch.isfinite(q).all() and torch.isfinite(t).all()
    assert set(model.config) == {"name", *PRESETS[name].defaults}
    json.dumps(model.config)


def test_presets_registered():
    assert list_presets() == ["resnet34-pose", "hourglass-pose", "hourglasssum-pose"]
    assert _small("hourglass-pose").decoder.fusion == "concat"
    assert _small("hourglasssum-pose").decoder.fusion == "sum"
    assert _small("resnet34-pose").decoder is None


def test_paper_hourglass_pose_at_224(generator):
    """The paper-faithful model (~230M parameters; the only full-size build in the suite)."""
    torch.manual_seed(0)
    model = build_model("hourglass-pose", weights=None).eval()
    assert model.regressor.fc.in_features == 100_352
    assert count_parameters(model) == describe_presets()[1]["parameters"]
    with torch.no_grad():
        q, t = model(torch.randn(1, 3, 224, 224, generator=generator))
    assert q.shape == (1, 4) and t.shape == (1, 3)


@pytest.mark.parametrize(("fusion", "head"), [("concat", "conv"), ("sum", "spp"), ("none", "conv")])
def test_gradients_reach_encoder(fusion, head, generator):
    model = _small(fusion=fusion, head=head).train()
    q, t = model(torch.randn(2, 3, *SMALL, generator=generator))
    (q.square().sum() + t.square().sum()).backward()
    grad = model.encoder.conv1.weight.grad
    assert grad is not None and torch.count_nonzero(grad) > 0
    assert all(p.grad is not None for p in model.parameters())


def test_eval_quaternions_unit_canonical(generator):
    model = _small(head="spp")
    x = torch.randn(8, 3, *SMALL, generator=generator)
    model.train()
    q_raw, _ = model(x)
    assert not torch.allclose(q_raw.norm(dim=-1), torch.ones(8))
    model.eval()
    with torch.no_grad():
        q, _ = model(x)
    torch.testing.assert_close(q.norm(dim=-1), torch.ones(8))
    assert (q[:, 0] >= 0).all()


def test_channels_last(generator):
    model = _small(fusion="sum").eval()
    x = torch.randn(2, 3, *SMALL, generator=generator)
    with torch.no_grad():
        q, t = model(x)
        model = model.to(memory_format=torch.channels_last)
        q_cl, t_cl = model(x.contiguous(memory_format=torch.channels_last))
    torch.testing.assert_close(q_cl, q, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(t_cl, t, atol=1e-4, rtol=1e-4)


def test_model_from_config_round_trip(tmp_path, monkeypatch):
    model = _small("hourglasssum-pose", head="spp", spp_levels=(1, 3), dropout=0.2, hidden=64)
    config = json.loads(json.dumps(model.config))
    assert config == {
        "name": "hourglasssum-pose",
        "dropout": 0.2,
        "encoder": "resnet34",
        "fusion": "sum",
        "head": "spp",
        "hidden": 64,
        "input_size": [64, 64],
        "spp_levels": [1, 3],
        "weights": None,
    }
    # Rebuilding never needs ImageNet weights, even when the config recorded them.
    monkeypatch.setenv("TORCH_HOME", str(tmp_path))
    monkeypatch.setattr(encoder_module, "_download_imagenet_state_dict", lambda arch: 1 / 0)
    config["weights"] = "imagenet"
    twin = model_from_config(config)
    assert twin.config == config
    ours = {k: v.shape for k, v in model.state_dict().items()}
    assert {k: v.shape for k, v in twin.state_dict().items()} == ours
    twin.load_state_dict(model.state_dict())


def test_model_from_config_loads_given_weights(tmp_path):
    donor = _small("resnet34-pose")
    path = tmp_path / "encoder.pth"
    torch.save(donor.encoder.state_dict(), path)
    twin = model_from_config(donor.config, weights=path)
    torch.testing.assert_close(twin.encoder.conv1.weight, donor.encoder.conv1.weight)
    assert twin.config["weights"] == str(path)


def test_unknown_preset():
    with pytest.raises(
        ValueError, match="valid presets: resnet34-pose, hourglass-pose, hourglasssum-pose"
    ):
        build_model("hourglass2-pose")
    with pytest.raises(ValueError, match="no 'name'"):
        model_from_config({"fusion": "sum"})


def test_unknown_option():
    with pytest.raises(
        ValueError, match="unknown option.*fuse.*valid options: dropout, encoder, fusion, head"
    ):
        build_model("hourglass-pose", fuse="sum")
    with pytest.raises(
        ValueError,
        match="fusion.*resnet34-pose.*valid options: dropout, encoder, hidden, input_size, weights",
    ):
        build_model("resnet34-pose", fusion="sum")


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"fusion": "max"}, "none, concat, sum"),
        ({"head": "fc"}, "conv, spp"),
        ({"input_size": (100, 100)}, "multiples of 32"),
        ({"input_size": (64,)}, "2 positive integers"),
        ({"spp_levels": (1, 0)}, "positive integers"),
        ({"dropout": 1.0}, r"\[0, 1\)"),
        ({"hidden": 0}, "positive integer"),
        ({"weights": 3}, "'imagenet', None or a path"),
    ],
)
def test_invalid_option_values(options, match):
    with pytest.raises(ValueError, match=match):
        build_model("hourglass-pose", **{"weights": None, **options})


def test_weights_none_string_means_random():
    assert _small("resnet34-pose").config["weights"] is None
    assert build_model("resnet34-pose", weights="none", input_size=SMALL).config["weights"] is None


def test_describe_presets():
    rows = describe_presets()
    assert [r["name"] for r in rows] == list_presets()
    by_name = {r["name"]: r for r in rows}
    assert (
        by_name["hourglass-pose"]["fusion"] == "concat"
        and by_name["hourglass-pose"]["head"] == "conv"
    )
    assert by_name["hourglasssum-pose"]["fusion"] == "sum"
    assert by_name["resnet34-pose"]["parameters"] == 22_353_735
    assert by_name["hourglass-pose"]["parameters"] > 205_000_000
    small = {r["name"]: r["parameters"] for r in describe_presets(input_size=SMALL)}
    assert small["hourglass-pose"] == count_parameters(_small("hourglass-pose"))
    json.dumps(rows)


def test_spp_head_far_smaller_than_conv_head():
    with torch.device("meta"):
        conv = model_from_config({"name": "hourglasssum-pose"})
        spp = model_from_config({"name": "hourglasssum-pose", "head": "spp"})
    assert count_parameters(spp) < count_parameters(conv) / 8
    assert count_parameters(spp.regressor) < 3_000_000


def test_rejects_bad_images():
    model = _small("resnet34-pose")
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        model(torch.zeros(2, 1, *SMALL))


def test_resnet34_is_the_default_and_bit_identical_to_torchvisions():
    from torchvision.models import resnet34

    model = _small("hourglasssum-pose")
    assert model.config["encoder"] == "resnet34"
    torch.manual_seed(0)
    reference = resnet34(weights=None).state_dict()  # drawn first, as the encoder is
    for key, value in model.encoder.state_dict().items():
        assert torch.equal(value, reference[key]), key
    assert torch.equal(
        _small("hourglasssum-pose", encoder="resnet34").regressor.fc.weight,
        model.regressor.fc.weight,
    )


def test_a_config_without_an_encoder_rebuilds_resnet34():
    """Checkpoints written before the encoder registry have no ``encoder`` key."""
    with torch.device("meta"):
        model = model_from_config({"name": "hourglass-pose", "input_size": [64, 64]})
    assert model.config["encoder"] == "resnet34"
    assert count_parameters(model.encoder) == 21_284_672


@pytest.mark.parametrize(
    "encoder, widths", [("resnet18", (64, 128, 256, 512)), ("resnet50", (256, 512, 1024, 2048))]
)
def test_the_decoder_follows_the_encoders_widths(encoder, widths):
    with torch.device("meta"):
        model = build_model("hourglass-pose", weights=None, encoder=encoder, input_size=SMALL)
    assert model.decoder.upconv1[0].in_channels == widths[3]
    assert model.decoder.upconv3[0].out_channels == widths[0]
    assert model.decoder.out_channels == 2 * widths[0]  # concat fusion


@pytest.mark.parametrize("encoder", ["resnet99", "timm:", "os:system", 3])
def test_unknown_encoder_names_the_option_and_the_valid_ones(encoder):
    with pytest.raises(
        ValueError,
        match=r"encoder=.* is not a registered encoder; choose one "
        r"of resnet18, resnet34, resnet50, .*timm:NAME",
    ):
        _small(encoder=encoder)


def test_a_preset_option_without_a_validator_is_refused_at_registration():
    bad = Preset(
        "odd-pose",
        "x",
        {**PRESETS["resnet34-pose"].defaults, "widths": 3},
        PRESETS["resnet34-pose"].build,
    )
    with pytest.raises(
        ValueError,
        match=r"'odd-pose': option\(s\) widths have no validator.*"
        r"shared validators: encoder, fusion",
    ):
        register_preset(bad)
    assert "odd-pose" not in PRESETS


def test_a_preset_brings_its_own_validator(monkeypatch):
    def widths(name, value):
        if value not in (2, 3):
            raise ValueError(f"{name} must be 2 or 3, got {value!r}")
        return value

    preset = Preset(
        "odd-pose",
        "x",
        {**PRESETS["resnet34-pose"].defaults, "widths": 3},
        lambda config, encoder: PRESETS["resnet34-pose"].build(config, encoder),
        validators={"widths": widths},
    )
    monkeypatch.setitem(PRESETS, "odd-pose", preset)
    with torch.device("meta"):
        assert model_from_config({"name": "odd-pose", "widths": 2}).config["widths"] == 2
        with pytest.raises(ValueError, match="widths must be 2 or 3, got 5"):
            model_from_config({"name": "odd-pose", "widths": 5})


def test_a_preset_put_in_the_registry_by_hand_names_an_unchecked_option(monkeypatch):
    preset = Preset(
        "odd-pose",
        "x",
        {**PRESETS["resnet34-pose"].defaults, "widths": 3},
        PRESETS["resnet34-pose"].build,
    )
    monkeypatch.setitem(PRESETS, "odd-pose", preset)
    with pytest.raises(
        ValueError,
        match="'odd-pose': option 'widths' has no validator; options with one: dropout, encoder",
    ):
        model_from_config({"name": "odd-pose"})
