"""hgloc.reporting.tables: result tables, the presets table, and the files they may replace."""

from __future__ import annotations

import pytest

from hgloc.core.errors import HglocError
from hgloc.reporting import tables
from tests import helpers

_summary = helpers.summary_record


def test_tables():
    paper = {"median_translation_m": 0.15, "median_rotation_deg": 6.17}
    table = tables.results_table([_summary(paper=paper), _summary(scene="fire")])
    lines = table.splitlines()
    assert lines[0] == tables.RESULTS_HEADER and len(lines) == 4
    assert "| chess | hourglasssum-pose | 10 | 0.20m, 7.50° | 0.15m, 6.17° | 60.0% |" == lines[2]
    assert "| — |" in lines[3]
    rows = tables.variants_table([_summary(variant="sum")]).splitlines()
    assert rows[0] == tables.VARIANTS_HEADER
    assert rows[2] == "| chess | sum | 0.20m, 7.50° | — | 0.30m, 9.00° | 60.0% | 10 |"
    demo = tables.demo_table(
        "room", _summary(), _summary(median_translation_m=0.4, median_rotation_deg=15.0)
    )
    assert "| room | hourglasssum-pose (demo) | 0.20m, 7.50° | 0.50x, 0.50x |" in demo
    lines = tables.eval_lines(
        {**_summary(), "checkpoint": "run/final.pt", "outputs": ["a/summary.json", "a/cdf.png"]}
    )
    assert lines[0].startswith("chess") and "selected on: final" in lines[1]
    assert lines[-1] == "  wrote a/summary.json, a/cdf.png"
    assert "mean-pose" in tables.baseline_line(_summary(model="mean-pose"))


def test_presets_table_is_what_hgloc_models_prints(capsys):
    from hgloc.cli.main import main
    from hgloc.models import describe_presets

    assert main(["models"]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith(tables.presets_table(describe_presets()))
    text = tables.presets_table([{"name": "a", "params": 1234567, "head": None}])
    assert text == "name  params     head\na     1,234,567  -\n"


def test_write_table_refuses_other_files(tmp_path):
    table = tmp_path / "t.md"
    tables.write_table(table, tables.results_table([_summary()]))
    tables.write_table(table, tables.results_table([_summary(scene="fire")]))  # ours: replaced
    assert "fire" in table.read_text()
    note = tmp_path / "notes.md"
    note.write_text("# my notes\n")
    with pytest.raises(HglocError, match="notes.md: exists and is not a results table"):
        tables.write_table(note, "| x |\n")
    assert note.read_text() == "# my notes\n"
    report = tmp_path / "report.md"
    report.write_text("# title\n\n" + tables.variants_table([_summary(variant="v")]))
    assert tables.is_our_table(report)


def _seeded(variant, seed, t, **extra):
    return _summary(variant=variant, seed=seed, median_translation_m=t, **extra)


def test_variants_table_over_seeds_and_its_notes():
    runs = [
        _seeded("a", 0, 0.2),
        _seeded("a", 1, 0.21),
        _seeded("b", 0, 0.5),
        _seeded("b", 1, 0.52),
    ]
    lines = tables.variants_table(runs).splitlines()
    assert lines[0] == tables.VARIANTS_HEADER and len(lines) == 6
    assert lines[2].startswith("| chess | a | 0.21 ± 0.01m, 7.50 ± 0.00° | — |")
    assert "| chess | b | 0.51 ± 0.01m*, 7.50 ± 0.00° |" in lines[3]  # beyond both spreads
    assert "60.0 ± 0.0%" in lines[3] and "N = 2 seeds (0, 1)" in lines[5]


def test_why_the_paper_column_is_empty_and_the_paper_beta_label():
    note = "paper: not this variant (loss learned)"
    paper_beta = {"beta_source": "paper test results", "beta_note": "x", "beta": 3.0}
    rows = tables.variants_table([_summary(variant="learned", paper_note=note, **paper_beta)])
    assert f"| chess | learned † | 0.20m, 7.50° | {note} |" in rows
    assert "† beta derived from the paper's test results (--beta paper): learned/chess." in rows
    assert note in tables.results_table([_summary(paper_note=note)])
    lines = tables.eval_lines({**_summary(paper_note=note, **paper_beta), "checkpoint": "c"})
    assert lines[0].endswith(f"({note})") and lines[2] == "  beta 3.0: x"
