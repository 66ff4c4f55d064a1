"""The "fail loudly" cases seen by a demanding user, end to end through the CLI.

(Geometry, prepare, checkpoint files and localize inputs have their own tests:
test_geometry, data/test_prepare_failures, test_checkpoint, test_localize.)
"""

from __future__ import annotations

import json
import shutil

import helpers
import pytest
import torch

from hgloc.checkpoint import load_checkpoint
from hgloc.cli.main import main

_checkpoint = helpers.tiny_checkpoint


def _zero_q(model):
    with torch.no_grad():
        model.regressor.fc_q.weight.zero_()
        model.regressor.fc_q.bias.zero_()


def test_eval_of_a_model_predicting_zero_quaternions_writes_its_summary(
    tiny_data, tmp_path, capsys
):
    # --lr 1e6 once left a model whose q was (0, 0, 0, 0): eval reported 0 deg, then died on
    # a plot after writing errors.csv but no summary.json.
    data, _ = tiny_data
    ckpt = _checkpoint(tiny_data, tmp_path / "zero.pt", _zero_q)
    out = tmp_path / "eval"
    with pytest.warns(UserWarning, match="no frame has finite errors"):
        code = main(["eval", "--checkpoint", str(ckpt), "--data", str(data), "--out", str(out),
                     "--device", "cpu"])  # fmt: skip
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["invalid_frames"] == summary["frames"] == 12
    assert summary["median_rotation_deg"] == float("inf")
    assert all(v == 0 for v in summary["accuracy"].values())


def test_eval_and_localize_refuse_non_finite_weights_by_name(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    good = _checkpoint(tiny_data, tmp_path / "good.pt")
    ckpt = load_checkpoint(good)
    key = next(k for k in ckpt["model"] if k.endswith("fc_q.weight"))
    ckpt["model"][key][0, 0] = float("nan")
    bad = tmp_path / "diverged.pt"
    torch.save(ckpt, bad)  # as an old, diverged run would have left it
    frame = next((data.parent / "raw" / scene / "seq-03").glob("*.color.png"))
    for argv in (["eval", "--checkpoint", str(bad), "--data", str(data)],
                 ["localize", "--checkpoint", str(bad), str(frame)]):  # fmt: skip
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert "diverged.pt" in err and "non-finite weights" in err


def test_eval_table_never_replaces_a_checkpoint(tiny_data, tmp_path, capsys):
    data, _ = tiny_data
    ckpt = _checkpoint(tiny_data, tmp_path / "final.pt")
    before = ckpt.read_bytes()
    assert main(["eval", "--checkpoint", str(ckpt), "--data", str(data), "--table", str(ckpt)]) == 1
    assert "final.pt" in capsys.readouterr().err
    assert ckpt.read_bytes() == before


def test_a_scene_with_one_training_frame_fails_before_any_file(tmp_path, capsys):
    from hgloc.data.prepare.pipeline import prepare
    from hgloc.synth import synth_scene

    synth_scene(tmp_path / "raw", scene="one", train_seqs=(1,), test_seqs=(2,), frames=1,
                seed=0, image_size=(48, 64), progress=False)  # fmt: skip
    prepare(tmp_path / "raw", tmp_path / "data", workers=0, image_size=32, progress=False)
    out = tmp_path / "run"
    code = main(["train", "--data", str(tmp_path / "data"), "--scene", "one", "--out", str(out),
                 "--encoder-weights", "none", "--head", "spp", "--crop-size", "32",
                 "--batch-size", "8", "--workers", "0", "--no-progress"])  # fmt: skip
    assert code == 1
    assert "1 training frame(s)" in capsys.readouterr().err
    assert not out.exists()


def test_matrix_rules_are_the_readers_rules():
    from hgloc.data.readers.sevenscenes.layout import parse_pose
    from hgloc.geometry import matrix_to_pose

    T = torch.eye(4)
    T[3, 3] = 5
    with pytest.raises(ValueError, match="last row") as lib:
        matrix_to_pose(T)
    text = "\n".join(" ".join(f"{v:g}" for v in row) for row in T.tolist())
    with pytest.raises(ValueError) as reader:
        parse_pose(text, "frame-000000.pose.txt")
    assert str(lib.value) in str(reader.value) and "frame-000000.pose.txt" in str(reader.value)


def test_recipe_small_images_one_line_error(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    recipes = Path(__file__).resolve().parents[1] / "recipes"
    proc = subprocess.run(
        [sys.executable, str(recipes / "table1.py"), "--smoke", "--out", str(tmp_path / "t"),
         "--image-size", "24", "--device", "cpu", "--no-progress"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "larger than the prepared images" in proc.stderr
    shutil.rmtree(tmp_path / "t", ignore_errors=True)
