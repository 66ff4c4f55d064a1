"""hgloc export: torch.export and ONNX programs that run without hgloc and agree with localize."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import pytest
import torch

from hgloc.cli.main import main
from hgloc.deploy.localize import LocalizeConfig, localize
from tests.helpers import tiny_checkpoint

HAS_ONNX = all(importlib.util.find_spec(m) for m in ("onnx", "onnxscript", "onnxruntime"))


def _checkpoint(tiny_data, path, *, with_data: bool = True):
    data, scene = tiny_data
    extra = {"train_config": {"data": str(data), "scene": scene}} if with_data else {}
    return tiny_checkpoint(tiny_data, path, epoch=0, **extra)


@pytest.fixture(scope="module")
def exported(tiny_data, tmp_path_factory):
    """``hgloc export`` of an untrained tiny model (48x64 renders stored at smaller side 32)."""
    root = tmp_path_factory.mktemp("export")
    ckpt = _checkpoint(tiny_data, root / "model.pt")
    formats = "pt2,onnx" if HAS_ONNX else "pt2"
    assert main(["export", str(ckpt), "--out", str(root / "deploy"), "--formats", formats]) == 0
    return ckpt, root / "deploy"


@pytest.fixture(scope="module")
def frames(tiny_data):
    data, scene = tiny_data
    return sorted((data.parent / "raw" / scene / "seq-03").glob("*.color.png"))[:5]


#: Runs in a fresh interpreter that cannot import hgloc (nor kornia or torchvision).
_RUNNER = r"""
import json, sys

class _Blocked:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("hgloc", "kornia", "torchvision"):
            raise ImportError(f"{name} is blocked in this test")
        return None

sys.meta_path.insert(0, _Blocked())
import numpy as np

kind, model, images = sys.argv[1:4]
x = np.load(images)
if kind == "pt2":
    import torch

    q, t = torch.export.load(model).module()(torch.from_numpy(x))
    q, t = q.numpy(), t.numpy()
else:
    import onnxruntime as ort

    q, t = ort.InferenceSession(model, providers=["CPUExecutionProvider"]).run(None, {"image": x})
try:
    import hgloc  # noqa: F401
    print("hgloc importable", file=sys.stderr)
    sys.exit(3)
except ImportError:
    pass
print(json.dumps({"q": q.tolist(), "t": t.tolist()}))
"""


def _run_isolated(kind, model, frames, tmp_path):
    import numpy as np

    from hgloc.data.images import read_image

    x = torch.stack([read_image(f).permute(1, 2, 0) for f in frames]).numpy()
    np.save(tmp_path / "images.npy", x)
    script = tmp_path / "run.py"
    script.write_text(_RUNNER)
    done = subprocess.run(
        [sys.executable, "-I", str(script), kind, str(model), str(tmp_path / "images.npy")],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.splitlines()[-1])


def _assert_agrees(out, records):
    q = torch.tensor(out["q"], dtype=torch.float64)
    t = torch.tensor(out["t"], dtype=torch.float64)
    q_ref = torch.tensor([r["q"] for r in records], dtype=torch.float64)
    t_ref = torch.tensor([r["t"] for r in records], dtype=torch.float64)
    assert bool((q[:, 0] >= 0).all())
    assert float((q - q_ref).abs().max()) < 1e-4 and float((t - t_ref).abs().max()) < 1e-4


def test_model_json(exported):
    _, out = exported
    info = json.loads((out / "model.json").read_text())
    assert info["input"]["shape"] == ["batch", 48, 64, 3] and info["input"]["dtype"] == "uint8"
    assert info["input"]["size_from"].endswith("manifest.json")
    assert info["scene"] == "tinyroom" and "camera-to-world" in info["conventions"]
    assert info["preprocessing_inside"]["resize"]["to"] == [32, 42]
    assert info["preprocessing_inside"]["center_crop"] == {"size": [32, 32], "top_left": [0, 5]}
    assert (out / "model.pt2").stat().st_size > 0
    assert info["pose_source"] == "original"  # a checkpoint from before pose sets


def test_model_json_names_the_pose_set(tiny_data, tmp_path):
    ckpt = tiny_checkpoint(tiny_data, tmp_path / "m.pt", train_config={"pose_source": "sfm"})
    out = tmp_path / "deploy"
    argv = ["export", str(ckpt), "--out", str(out), "--formats", "pt2", "--no-check"]
    assert main([*argv, "--input-size", "48x64"]) == 0
    assert json.loads((out / "model.json").read_text())["pose_source"] == "sfm"


def test_rerun_replaces_its_own_files_and_refuses_foreign_ones(tiny_data, tmp_path, capsys):
    """A torch.export archive of someone else's model used to be replaced: it looked like ours."""
    from hgloc.core.ownership import read_record

    ckpt = _checkpoint(tiny_data, tmp_path / "m.pt")
    out = tmp_path / "deploy"
    argv = ["export", str(ckpt), "--out", str(out), "--formats", "pt2", "--no-check"]
    assert main(argv) == 0 and main(argv) == 0  # the rerun replaces what the first wrote
    assert set(read_record(out)) == {"model.json", "model.pt2"}
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "model.pt2").write_bytes((out / "model.pt2").read_bytes())  # a valid program
    (theirs / "model.json").write_text('{"format": "hgloc-deployed-model"}\n')
    assert main([*argv[:3], str(theirs), *argv[4:]]) == 1
    err = capsys.readouterr().err
    assert f"2 files exist that are not a file hgloc export wrote: {theirs / 'model.json'}, " in err
    assert (theirs / "model.json").read_text() == '{"format": "hgloc-deployed-model"}\n'


def test_pt2_without_hgloc_agrees_with_localize(exported, frames, tmp_path):
    ckpt, out = exported
    records = list(localize(LocalizeConfig(checkpoint=ckpt, device="cpu"), frames))
    _assert_agrees(_run_isolated("pt2", out / "model.pt2", frames, tmp_path), records)


@pytest.mark.skipif(not HAS_ONNX, reason="onnx, onnxscript or onnxruntime not installed")
def test_onnx_without_hgloc_agrees_with_localize(exported, frames, tmp_path):
    ckpt, out = exported
    records = list(localize(LocalizeConfig(checkpoint=ckpt, device="cpu"), frames))
    _assert_agrees(_run_isolated("onnx", out / "model.onnx", frames, tmp_path), records)


def test_missing_source_size_and_input_size(tiny_data, tmp_path, capsys):
    ckpt = _checkpoint(tiny_data, tmp_path / "bare.pt", with_data=False)
    assert main(["export", str(ckpt), "--out", str(tmp_path / "x"), "--formats", "pt2"]) == 1
    err = capsys.readouterr().err
    assert "bare.pt" in err and "--input-size HxW" in err and not (tmp_path / "x").exists()
    assert (
        main(
            [
                "export",
                str(ckpt),
                "--out",
                str(tmp_path / "x"),
                "--formats",
                "pt2",
                "--input-size",
                "20x30",
            ]
        )
        == 1
    )
    assert "smallest accepted smaller side is 32" in capsys.readouterr().err
    assert (
        main(
            [
                "export",
                str(ckpt),
                "--out",
                str(tmp_path / "x"),
                "--formats",
                "pt2",
                "--input-size",
                "40x60",
                "--no-check",
            ]
        )
        == 0
    )
    info = json.loads((tmp_path / "x" / "model.json").read_text())
    assert (
        info["input"]["shape"] == ["batch", 40, 60, 3]
        and info["input"]["size_from"] == "--input-size"
    )
    assert info["files"] == {"pt2": "model.pt2"}


def test_refuses_foreign_files_and_missing_onnx(tiny_data, tmp_path, capsys, monkeypatch):
    import hgloc.deploy.export as ex

    ckpt = _checkpoint(tiny_data, tmp_path / "m.pt")
    out = tmp_path / "deploy"
    out.mkdir()
    (out / "model.json").write_text('{"mine": true}\n')
    assert main(["export", str(ckpt), "--out", str(out), "--formats", "pt2"]) == 1
    assert "model.json: exists and is not a file hgloc export wrote" in capsys.readouterr().err
    assert (out / "model.json").read_text() == '{"mine": true}\n'
    assert sorted(p.name for p in out.iterdir()) == ["model.json"]
    monkeypatch.setattr(ex, "_onnx_available", lambda: False)
    assert main(["export", str(ckpt), "--out", str(tmp_path / "y")]) == 1
    err = capsys.readouterr().err
    assert "pip install 'hgloc[export]'" in err and "--formats pt2" in err
    assert main(["export", str(ckpt), "--out", str(tmp_path / "y"), "--formats", "tflite"]) == 2
