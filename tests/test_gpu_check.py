"""The prepared device check runs (as a CPU dry run), so a session with a GPU can use it as is."""

from __future__ import annotations

import json

import pytest


def test_gpu_check_dry_run(tmp_path):
    gpu_check = pytest.importorskip("benchmarks.gpu_check")
    report = gpu_check.main(["--device", "cpu", "--quick", "--out", str(tmp_path / "g.json")])
    saved = json.loads((tmp_path / "g.json").read_text())
    assert saved["device"]["device"] == "cpu"
    assert [r["variant"] for r in report["train_step"]][:2] == [
        "adam default (baseline)",
        "adam fused",
    ]
    assert saved["end_to_end"]["precision"] == "fp32" and saved["end_to_end"]["eval_frames"] == 6
