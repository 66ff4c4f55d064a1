"""hgloc.deploy.refine: hgloc refine's checks before any work (its results: tests/e2e/test_refine.py)."""

from __future__ import annotations

import pytest

from hgloc.core.errors import DataError, HglocError
from hgloc.deploy.refine import RefineEstimatesConfig, run_refine

LINE = "seq-03/frame-{:06d}.color.png 1 0 0 0 0.1 0.2 0.3\n"


def _config(depth_scene, tmp_path, lines, **kw):
    data, scene, raw = depth_scene
    est = tmp_path / "est.txt"
    est.write_text("".join(lines))
    base = dict(
        estimates=est, data=data, images=raw / scene, output=tmp_path / "out.txt", progress="off"
    )
    return RefineEstimatesConfig(**{**base, **kw})


def test_missing_images_are_listed_before_any_work(depth_scene, tmp_path):
    config = _config(depth_scene, tmp_path, [LINE.format(0), LINE.format(990), LINE.format(991)])
    with pytest.raises(DataError, match=r"2 of 3 images .*frame-000990"):
        run_refine(config)
    assert not config.output.exists()


def test_an_empty_estimates_file_is_an_error(depth_scene, tmp_path):
    config = _config(depth_scene, tmp_path, [])
    with pytest.raises(DataError, match="no estimates"):
        run_refine(config)


def test_a_foreign_output_is_refused(depth_scene, tmp_path):
    config = _config(depth_scene, tmp_path, [LINE.format(0)])
    config.output.write_text("the user's notes\n")
    with pytest.raises(HglocError, match="out.txt"):
        run_refine(config)
    assert config.output.read_text() == "the user's notes\n"


def test_the_estimates_are_never_the_output(depth_scene, tmp_path):
    config = _config(depth_scene, tmp_path, [LINE.format(0)])
    same = RefineEstimatesConfig(**{**config.__dict__, "output": config.estimates})
    with pytest.raises(HglocError, match="input"):
        run_refine(same)


def test_an_unknown_scene_is_named(depth_scene, tmp_path):
    config = _config(depth_scene, tmp_path, [LINE.format(0)], scene="nowhere")
    with pytest.raises(DataError, match="nowhere"):
        run_refine(config)
    with pytest.raises(ValueError, match="references"):
        _config(depth_scene, tmp_path, [LINE.format(0)], references=0)


def test_device_cuda_without_cuda_is_named_before_any_work(depth_scene, tmp_path, monkeypatch):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    config = _config(depth_scene, tmp_path, [LINE.format(0)], device="cuda")
    with pytest.raises(HglocError, match="--device cuda was asked for, but CUDA is not available"):
        run_refine(config)
    assert not config.output.exists()
