"""The prepared device check, end to end as a CPU dry run."""

from __future__ import annotations

import json

import pytest


@pytest.mark.slow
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
    assert len(saved["end_to_end"]["novel_views_images_per_s_by_epoch"]) == 2
    assert saved["warp_view"][0]["case"].startswith("warp_view 4x3x64x85 on cpu")
    refine = saved["refine"]
    assert refine["queries"] == 1 and refine["reference_frames"] == 6
    assert refine["refine_s_per_query"] > 0 and refine["network_forward_s"] > 0
    assert refine["features_device"] == "cpu" and refine["cpu_features"]["build_s"] > 0
    budget = saved["table1_budget"]
    assert budget["note"].startswith("NOTE: measured at batch 8, crop 32")
    before, after = budget["projection"][0], budget["projection"][-1]
    assert before["last.pt"].startswith("every epoch") and after["last.pt"].startswith("every 10")
    assert after["checkpoints"] < before["checkpoints"]
