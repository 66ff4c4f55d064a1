"""hgloc.paper: the paper column only for the paper's variant; the beta from its test results."""

from __future__ import annotations

import pytest

from hgloc.paper import (
    PAPER_TEST_BETA,
    SEVEN_SCENES,
    paper_method,
    paper_mismatch,
    paper_note,
    paper_row,
    paper_test_beta,
)

MODEL = {
    "name": "hourglasssum-pose",
    "fusion": "sum",
    "head": "conv",
    "hidden": 2048,
    "dropout": 0.5,
    "weights": "imagenet",
    "input_size": [224, 224],
}
TRAIN = {"loss": "beta", "encoder_weights": "imagenet"}


def test_the_paper_row_for_the_papers_variant():
    assert paper_row("chess", MODEL, TRAIN) == {
        "method": "HourglassSum-Pose",
        "median_translation_m": 0.15,
        "median_rotation_deg": 6.17,
    }
    assert paper_row("chess", {**MODEL, "fusion": "concat"}, TRAIN)["median_rotation_deg"] == 6.53
    # torchvision's ImageNet file given by path (offline) is the ImageNet encoder.
    offline = {**MODEL, "weights": "/w/resnet34-b627a593.pth"}
    assert paper_method(offline, TRAIN) == "HourglassSum-Pose"
    assert paper_note("chess", MODEL, TRAIN) is None
    # A config that names its encoder (since the registry) or not (before it: ResNet34's).
    assert paper_method({**MODEL, "encoder": "resnet34"}, TRAIN) == "HourglassSum-Pose"
    assert paper_row("smokeroom", MODEL, TRAIN) is None and paper_note("smokeroom", MODEL) is None


@pytest.mark.parametrize(
    ("model", "train", "manifest", "why"),
    [
        ({"fusion": "none"}, {}, None, "fusion none"),
        ({"head": "spp"}, {}, None, "head spp"),
        ({"encoder": "resnet18"}, {}, None, "encoder resnet18"),
        ({"encoder": "timm:resnet34"}, {}, None, "encoder timm:resnet34"),
        ({"weights": None}, {}, None, "encoder weights none"),
        ({"weights": "/w/other.pth"}, {}, None, "encoder weights /w/other.pth"),
        ({}, {"loss": "learned"}, None, "loss learned"),
        ({"hidden": 64}, {}, None, "hidden 64"),
        ({"dropout": 0.2}, {}, None, "dropout 0.2"),
        ({"input_size": [32, 32]}, {}, None, "crop 32x32"),
        ({}, {"pose_source": "pgt-sfm"}, None, "poses pgt-sfm"),
        ({}, {}, {"pose_source": "pgt-sfm"}, "poses pgt-sfm"),
        ({"weights": None, "hidden": 64}, {"loss": "learned"}, None, "encoder weights none"),
    ],
)
def test_any_other_setting_empties_the_paper_column_and_says_which(model, train, manifest, why):
    m, t = {**MODEL, **model}, {**TRAIN, **train}
    assert paper_row("chess", m, t, manifest) is None and paper_method(m, t, manifest) is None
    assert paper_mismatch(m, t, manifest) == why
    assert paper_note("chess", m, t, manifest) == f"paper: not this variant ({why})"


def test_a_run_without_its_loss_recorded_is_not_the_papers():
    assert paper_row("chess", MODEL, {}) is None
    assert paper_note("chess", MODEL, {}) == "paper: not this variant (loss not recorded)"
    resnet = {"name": "resnet34-pose", **{k: MODEL[k] for k in ("hidden", "dropout", "weights")}}
    assert paper_note("chess", {**resnet, "input_size": [224, 224]}, TRAIN).endswith(
        "(fusion none)"
    )


def test_the_beta_from_the_papers_test_results_is_no_default():
    assert set(PAPER_TEST_BETA) == set(SEVEN_SCENES)
    assert paper_test_beta("pumpkin") == 4.0 and paper_test_beta("smokeroom") is None
    import hgloc.paper as paper

    assert not hasattr(paper, "DEFAULT_BETA") and not hasattr(paper, "default_beta")
