"""benchmarks/refine.py runs end to end on a few frames in the 7-Scenes layout (a smoke test)."""

from __future__ import annotations

import json
import math

from benchmarks import refine as bench


def test_the_benchmark_prints_and_writes_its_rows(depth_scene, tmp_path, capsys):
    _, scene, raw = depth_scene
    out = tmp_path / "refine.json"
    rows = bench.main(
        [
            "--frames",
            str(raw / scene / "seq-01"),
            "--size",
            "120",
            "--trials",
            "1",
            "--levels",
            "0.1:5",
            "--retrieval",
            "frustum",
            "--max-keypoints",
            "300",
            "--depth-camera",
            "synth",
            "--json",
            str(out),
        ]
    )
    assert [r["coarse"] for r in rows] == ["0.1 m / 5 deg"] and rows[0]["queries"] == 10
    assert math.isfinite(rows[0]["median_cm"]) and 0 <= rows[0]["accepted"] <= 1
    assert rows[0]["cpu_s_per_query"] > 0
    printed = capsys.readouterr().out
    assert "median cm" in printed and "0.1 m / 5 deg" in printed
    assert json.loads(out.read_text())["rows"][0]["queries"] == 10
