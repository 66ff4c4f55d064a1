"""hgloc.paper: the paper column only for the paper's variants."""

from __future__ import annotations


def test_paper_column_only_for_the_paper_variants():
    from hgloc.paper import paper_row

    base = {"name": "hourglasssum-pose", "fusion": "sum", "head": "conv", "hidden": 64}
    assert paper_row("chess", base) == {
        "method": "HourglassSum-Pose",
        "median_translation_m": 0.15,
        "median_rotation_deg": 6.17,
    }
    assert paper_row("chess", {**base, "fusion": "concat"})["median_rotation_deg"] == 6.53
    assert paper_row("chess", {**base, "fusion": "none"}) is None
    assert paper_row("chess", {**base, "head": "spp"}) is None
    assert paper_row("chess", {"name": "resnet34-pose", "hidden": 64}) is None
    assert paper_row("smokeroom", base) is None
