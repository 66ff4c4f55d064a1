"""Images/s of the exported models (``hgloc export``) against the eager model, on CPU.

All cases take the same uint8 camera images ``(B, H, W, 3)`` and do the whole job (resize,
centre crop, normalisation, model, canonical sign): the eager baseline is
``hgloc.deploy.model.DeployModel`` run by PyTorch; then its ``torch.export`` program
(``.module()``, as ``torch.export.load("model.pt2")`` gives it) and, with onnxruntime
installed, the ONNX model (whose resize is the exact matrix form, see hgloc.deploy.model). The cases
take turns and each keeps its fastest of ``--iters`` runs; ratios are to the eager baseline::

    .venv/bin/python -m benchmarks.export --input 480x640 --image-size 256 --crop 224 --batch 4
"""

from __future__ import annotations

import argparse
import importlib.util

import torch

from benchmarks import case_rows, fastest, print_rows
from hgloc.core.options import parse_size
from hgloc.deploy.export import export_onnx, export_program
from hgloc.deploy.model import DeployModel
from hgloc.models import model_from_config


def run(
    input_size=(480, 640), image_size=256, crop=224, batch=4, hidden=2048, iters=3
) -> list[dict]:
    """Return one row per case: ``case``, ``images_per_s`` (best run), ``ratio`` (to eager)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = model_from_config(
            {
                "name": "hourglasssum-pose",
                "head": "spp",
                "hidden": hidden,
                "input_size": (crop, crop),
                "weights": None,
            }
        ).eval()
    stats = ([0.5, 0.45, 0.4], [0.25, 0.25, 0.25])
    eager = DeployModel(model, input_size, image_size, (crop, crop), *stats).eval()
    x = torch.randint(
        0,
        256,
        (batch, *input_size, 3),
        dtype=torch.uint8,
        generator=torch.Generator().manual_seed(0),
    )
    program = export_program(eager).module()
    cases = {
        "eager DeployModel (baseline)": lambda: eager(x),
        "torch.export program (.pt2)": lambda: program(x),
    }
    if all(importlib.util.find_spec(m) for m in ("onnx", "onnxscript", "onnxruntime")):
        import onnxruntime as ort

        exact = DeployModel(
            model, input_size, image_size, (crop, crop), *stats, resize="exact"
        ).eval()
        session = ort.InferenceSession(
            export_onnx(exact).SerializeToString(), providers=["CPUExecutionProvider"]
        )
        feed = {"image": x.numpy()}
        cases["ONNX model, onnxruntime"] = lambda: session.run(None, feed)
    with torch.inference_mode():
        best = fastest(cases, iters)
    return case_rows(best, batch, "eager DeployModel (baseline)")


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    p.add_argument("--input", type=parse_size, default=(480, 640), help="camera image HxW")
    p.add_argument("--image-size", type=int, default=256, help="stored smaller side")
    p.add_argument("--crop", type=int, default=224)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--hidden", type=int, default=2048)
    p.add_argument("--iters", type=int, default=3)
    a = p.parse_args(argv)
    rows = run(tuple(a.input), a.image_size, a.crop, a.batch, a.hidden, a.iters)
    print(
        f"hourglasssum-pose head=spp hidden={a.hidden}: uint8 {a.input[0]}x{a.input[1]} -> "
        f"{a.image_size} -> crop {a.crop}, batch {a.batch}, CPU, {torch.get_num_threads()} threads, "
        f"torch {torch.__version__}"
    )
    print_rows(
        rows,
        [("case", "case", "32s"), ("img/s", "images_per_s", "8.2f"), ("x eager", "ratio", "7.2fx")],
    )
    return rows


if __name__ == "__main__":
    main()
