"""One variant's TrainConfig: the recipe's options, --smoke's overrides, resuming a last.pt."""

from __future__ import annotations

from pathlib import Path

import pytest

from hgloc.experiments.recipe import RecipeConfig
from hgloc.experiments.variants import SMOKE_EPOCHS, SMOKE_MODEL, SMOKE_TRAIN, Variant, train_config


def test_variant_defaults():
    v = Variant("base")
    assert (v.label, v.model, v.options, v.train) == ("base", "hourglasssum-pose", {}, {})
    assert Variant("a").options is not Variant("b").options  # no shared mutable default


def test_smoke_constants():
    assert SMOKE_TRAIN["crop_size"] == (32, 32) and SMOKE_TRAIN["encoder_weights"] is None
    assert SMOKE_MODEL == {"hidden": 64} and SMOKE_EPOCHS == 1


def test_the_recipe_options_reach_the_config(tmp_path):
    rc = RecipeConfig(
        out=tmp_path,
        epochs=7,
        device="cpu",
        workers=2,
        seed=3,
        encoder_weights="none",
        precision="fp32",
        progress="off",
    )
    v = Variant("sum", model="hourglass-pose", options={"fusion": "sum"}, train={"lr": 0.5})
    c = train_config(rc, Path("data"), "chess", v, tmp_path / "run")
    assert (c.data, c.scene, c.out, c.model) == (
        "data",
        "chess",
        str(tmp_path / "run"),
        "hourglass-pose",
    )
    assert c.model_options == {"fusion": "sum"} and c.lr == 0.5
    assert (c.epochs, c.device, c.workers, c.seed, c.precision) == (7, "cpu", 2, 3, "fp32")
    assert c.encoder_weights is None
    assert c.crop_size == (224, 224) and c.batch_size == 40
    assert (c.resume, c.overwrite) == (False, True)


def test_smoke_overrides_under_the_variant(tmp_path):
    rc = RecipeConfig(out=tmp_path, smoke=True)
    v = Variant("x", options={"hidden": 16, "head": "spp"}, train={"batch_size": 4})
    c = train_config(rc, tmp_path, "smokeroom", v, tmp_path / "run")
    assert c.model_options == {"hidden": 16, "head": "spp"}  # the variant's win over --smoke's
    assert c.batch_size == 4 and c.crop_size == (32, 32) and c.epochs == 1
    assert c.encoder_weights is None and c.workers == 0 and c.eval_every == 0
    plain = train_config(rc, tmp_path, "smokeroom", Variant("y"), tmp_path / "run")
    assert plain.model_options == {"hidden": 64} and plain.batch_size == 8


def test_command_line_sizes_win_over_the_variant(tmp_path):
    rc = RecipeConfig(out=tmp_path, smoke=True, crop_size=(48, 64), batch_size=2)
    v = Variant("x", train={"batch_size": 4, "crop_size": (16, 16)})
    c = train_config(rc, tmp_path, "s", v, tmp_path / "run")
    assert c.crop_size == (48, 64) and c.batch_size == 2


def test_a_run_with_last_pt_resumes(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "last.pt").write_bytes(b"")
    c = train_config(RecipeConfig(out=tmp_path), tmp_path, "s", Variant("x"), run)
    assert (c.resume, c.overwrite) == (True, False)


def test_seed_runs_one_seed_keeps_the_old_folders(tmp_path):
    from hgloc.experiments.variants import seed_runs

    v = Variant("sum")
    one = seed_runs(RecipeConfig(out=tmp_path, seed=3), [v], ["chess"])
    assert one == [(v, "chess", tmp_path / "runs" / "sum" / "chess", 3)]
    two = seed_runs(RecipeConfig(out=tmp_path, seed=3, seeds=2), [v], ["chess"])
    assert [(r, k) for _, _, r, k in two] == [
        (tmp_path / "runs" / "sum" / "chess" / "seed-3", 3),
        (tmp_path / "runs" / "sum" / "chess" / "seed-4", 4),
    ]
    configs = [
        train_config(RecipeConfig(out=tmp_path, seed=3, seeds=2), Path("d"), "chess", w, r)
        for w, _, r, _ in two
    ]
    assert [c.seed for c in configs] == [3, 4] and all(w.label == "sum" for w, *_ in two)


def test_the_recipe_beta_reaches_the_variants_without_their_own(tmp_path):
    rc = RecipeConfig(out=tmp_path, beta="paper")
    assert train_config(rc, Path("d"), "chess", Variant("a"), tmp_path / "r").beta == "paper"
    own = Variant("b", train={"beta": 5.0})
    assert train_config(rc, Path("d"), "chess", own, tmp_path / "r").beta == 5.0


def test_the_recipes_encoder_is_every_variants(tmp_path):
    plain = train_config(RecipeConfig(out=tmp_path), tmp_path, "s", Variant("x"), tmp_path / "r")
    assert "encoder" not in plain.model_options  # the preset's own: the paper's resnet34
    rc = RecipeConfig(out=tmp_path, encoder="resnet18")
    v = Variant("spp", options={"head": "spp", "encoder": "resnet50"})
    c = train_config(rc, tmp_path, "s", v, tmp_path / "r")
    assert c.model_options == {"head": "spp", "encoder": "resnet18"}  # the command line wins


def test_an_unknown_recipe_encoder_names_the_flag_and_the_encoders(tmp_path):
    with pytest.raises(ValueError, match=r"--encoder='vgg' is not a registered encoder.*resnet18"):
        RecipeConfig(out=tmp_path, encoder="vgg")
