"""hgloc.inference.refinement: the shared refinement flags, the refiner they build, its summary."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from hgloc.core.errors import DataError
from hgloc.inference.refinement import MAX_KEYPOINTS, build_refiner, refinement_summary
from hgloc.refine import REASONS, RefineConfig
from hgloc.reporting.tables import refinement_line


@dataclass
class _Res:
    reason: str
    inliers: int = 0
    matches: int = 0

    @property
    def accepted(self) -> bool:
        return self.reason == "accepted"


def test_summary_counts_every_query_by_reason():
    results = [
        _Res("accepted", 120, 300),
        _Res("accepted", 80, 200),
        _Res("too few inliers", 10, 50),
        _Res("no reference"),
        None,
    ]
    s = refinement_summary(results, seconds=2.5)
    assert s["queries"] == 5 and s["accepted"] == 2 and s["accepted_fraction"] == 0.4
    assert s["reasons"]["too few inliers"] == 1 and s["reasons"]["no pose"] == 1
    assert set(REASONS) <= set(s["reasons"]) and sum(s["reasons"].values()) == 5
    assert s["median_inliers"] == 80.0  # over the queries that reached PnP with inliers
    assert s["median_matches"] == 125.0 and s["seconds_per_query"] == 0.5
    line = refinement_line(s)
    assert line.startswith("refined: 2/5 poses accepted") and "too few inliers 1" in line


def test_summary_of_nothing():
    s = refinement_summary([])
    assert s["queries"] == 0 and s["accepted_fraction"] == 0.0 and s["median_inliers"] is None
    assert refinement_line(s) == "refined: 0/0 poses accepted"


def test_flag_defaults_are_the_refiner_s():
    from hgloc.evaluation.evaluate import EvalConfig

    config = EvalConfig(checkpoint=("x.pt",), data="d")
    assert config.references == RefineConfig().references
    assert config.min_inliers == RefineConfig().min_inliers
    assert config.max_keypoints == MAX_KEYPOINTS and config.features == "sift"


def test_shards_without_depth_are_a_named_error(tiny_data):
    data, scene = tiny_data
    with pytest.raises(DataError, match="depth"):
        build_refiner(data, scene, pose_source=None, progress="off")


def test_too_few_keypoints_are_refused(tiny_data):
    data, scene = tiny_data
    with pytest.raises(ValueError, match="max_keypoints"):
        build_refiner(data, scene, pose_source=None, max_keypoints=4)


def test_prepare_features_builds_the_cache_that_refine_then_reads(
    tiny_depth_data, tmp_path, capsys
):
    from hgloc.cli.main import main

    raw = tiny_depth_data[0].parent / "raw"
    out = tmp_path / "data"
    argv = ["prepare", "--root", str(raw), "--out", str(out), "--depth", "--image-size", "32"]
    assert main([*argv, "--features", "sift", "--max-keypoints", "200", "--progress", "off"]) == 0
    cache = out / "tinyroom" / "features-sift-200.h5"
    assert str(cache) in capsys.readouterr().out.splitlines()
    refiner = build_refiner(out, "tinyroom", pose_source=None, max_keypoints=200, progress="off")
    assert refiner.references.cache_path == cache and refiner.references.built is False


def test_prepare_features_of_a_format_without_depth_or_points_is_refused_first(tmp_path, capsys):
    from hgloc.cli.main import main

    argv = ["prepare", "--root", str(tmp_path), "--out", str(tmp_path / "out")]
    assert main([*argv, "--format", "cambridge", "--features", "sift"]) == 2
    assert "--features builds the references from registered depth" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_prepare_features_disk_without_weights_fails_before_preparing(
    tiny_depth_data, tmp_path, monkeypatch, capsys
):
    from hgloc.cli.main import main
    from hgloc.refine import features as features_module

    monkeypatch.setattr(features_module.torch.hub, "get_dir", lambda: str(tmp_path / "hub"))
    raw = tiny_depth_data[0].parent / "raw"
    argv = ["prepare", "--root", str(raw), "--out", str(tmp_path / "out"), "--depth"]
    assert main([*argv, "--features", "disk", "--progress", "off"]) == 1
    assert "never downloads them" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()  # nothing prepared first
