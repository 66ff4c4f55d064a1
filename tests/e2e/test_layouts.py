"""train + eval + localize on prepared Cambridge-layout and COLMAP-layout synthetic scenes."""

from __future__ import annotations

import importlib.util
import json
import math

import pytest

from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.deploy.localize import LocalizeConfig, localize
from hgloc.evaluation.evaluate import EvalConfig, evaluate
from hgloc.synth import synth_scene
from hgloc.training.train import train
from tests.helpers import tiny_config

_COLMAP = pytest.param(
    "colmap",
    marks=pytest.mark.skipif(
        importlib.util.find_spec("pycolmap") is None, reason="pycolmap not installed"
    ),
)


@pytest.mark.slow
@pytest.mark.parametrize("layout", ["cambridge", _COLMAP])
def test_train_eval_localize(layout, tmp_path):
    root = synth_scene(
        tmp_path / "raw",
        scene="room",
        layout=layout,
        train_seqs=(1, 2),
        test_seqs=(3,),
        frames=8,
        image_size=(48, 64),
        progress=False,
    )
    extra = {"test_list": root / "test_images.txt"} if layout == "colmap" else {}
    (manifest,) = prepare(
        PrepareConfig(
            root=root, out=tmp_path / "data", workers=0, image_size=32, progress=False, **extra
        )
    )
    m = json.loads(manifest.read_text())
    assert m["dataset"] == layout and m["splits"]["train"]["frames"] == 16
    run = train(tiny_config(tmp_path / "data", "room", tmp_path / "run", epochs=1, seed=0))
    summary = evaluate(
        EvalConfig(
            checkpoint=run / "final.pt",
            data=tmp_path / "data",
            scene="room",
            out=tmp_path / "eval",
            device="cpu",
            progress=False,
        )
    )
    assert math.isfinite(summary["median_translation_m"])
    assert math.isfinite(summary["median_rotation_deg"])
    # An unscaled COLMAP model is in model units, and the paper has no row for either.
    assert summary["units"] == m["units"] == ("model units" if layout == "colmap" else "m")
    assert summary["dataset"] == layout and summary["paper"] is None
    from hgloc.reporting.tables import results_table

    assert f"{summary['median_translation_m']:.2f} model units" in results_table([summary]) or (
        layout != "colmap"
    )
    images = root / "images" if layout == "colmap" else root
    files = [images / name for name in m["splits"]["test"]["names"][:2]]
    records = list(localize(LocalizeConfig(checkpoint=run / "final.pt", device="cpu"), files))
    assert [r["image"] for r in records] == [str(f) for f in files]
    assert all("error" not in r and len(r["q"]) == 4 and len(r["t"]) == 3 for r in records)
