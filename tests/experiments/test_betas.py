"""The beta of a finished run and the check that a skipped run matches the beta asked for."""

from __future__ import annotations

import json

import pytest

from hgloc.experiments import betas
from hgloc.experiments.recipe import RecipeConfig
from hgloc.experiments.variants import Variant


def test_a_finished_run_of_another_beta_rule_is_refused(tmp_path):
    from hgloc.core.errors import HglocError
    from hgloc.experiments.variants import train_config

    run = tmp_path / "run"
    run.mkdir()
    # A run from before the rules were named: its config.json's words, counted as --beta paper.
    (run / "config.json").write_text(
        json.dumps(
            {
                "beta": 3.0,
                "beta_source": "hgloc.paper.DEFAULT_BETA (balanced at the paper's errors)",
            }
        )
    )
    assert betas.beta_of({}, run) == {
        "beta": 3.0,
        "beta_source": "paper test results",
        "beta_note": "beta derived from the paper's test results",
    }
    default = train_config(RecipeConfig(out=tmp_path), tmp_path, "chess", Variant("a"), run)
    with pytest.raises(HglocError, match=r"trained with beta 3.0 \(paper test results\)"):
        betas.check_beta(default, {}, run)
    paper = train_config(
        RecipeConfig(out=tmp_path, beta="paper"), tmp_path, "chess", Variant("a"), run
    )
    betas.check_beta(paper, {}, run)  # the same rule: kept
    given = {"beta": 2.0, "beta_source": "given"}
    five = train_config(RecipeConfig(out=tmp_path, beta=5.0), tmp_path, "c", Variant("a"), run)
    with pytest.raises(HglocError, match="not the beta asked for now"):
        betas.check_beta(five, given, run)
