"""hgloc.reporting.seeds: mean ± std over seeds, the difference marks, the beta footnote."""

from __future__ import annotations

import math

from hgloc.reporting.seeds import (
    beta_footnote,
    differs,
    seed_groups,
    seeds_line,
    spread,
    spread_result,
)


def test_spread_is_the_mean_and_sample_std():
    assert spread([1.0]) == (1.0, 0.0)
    mean, std = spread([1.0, 2.0, 3.0])
    assert mean == 2.0 and math.isclose(std, 1.0)
    assert spread_result([0.2, 0.4], [10.0, 12.0]) == "0.30 ± 0.14m, 11.00 ± 1.41°"
    assert spread_result([0.2, 0.4], [None, None]) == "0.30 ± 0.14m, N/A"
    assert spread_result([1.0, 1.0], [1.0, 1.0], "model units").startswith(
        "1.00 ± 0.00 model units"
    )


def test_a_difference_is_marked_only_beyond_both_spreads():
    assert differs([1.0, 1.1], [2.0, 2.1])
    assert not differs([1.0, 3.0], [2.0, 2.1])  # inside the first spread
    assert not differs([2.0, 2.1], [1.0, 3.0])  # inside the second spread
    assert not differs([1.0], [5.0])  # one seed: no spread to compare with


def test_groups_seeds_line_and_the_beta_footnote():
    runs = [{"scene": "chess", "variant": v, "seed": k} for v in ("a", "b") for k in (0, 1)]
    assert [len(g) for g in seed_groups(runs)] == [2, 2]
    assert "N = 2 seeds (0, 1)" in seeds_line(runs)
    assert seeds_line(runs[:1]) == "" and beta_footnote(runs) == ""
    paper = [{**runs[0], "beta_source": "paper test results"}]
    assert beta_footnote(paper) == (
        "† beta derived from the paper's test results (--beta paper): a/chess."
    )
