"""Cost of Monte Carlo dropout (``--samples N``) against one plain forward pass.

Times, on the same batch and model (eval mode, random weights), a plain forward pass (the
baseline), ``hgloc.inference.dropout.mc_dropout_forward`` with the layers before the first
dropout shared (``share="features"``, hgloc's default) and with the images repeated
(``share="input"``, ``N`` times the work in one batch), and prints each one's time as a
multiple of the plain pass. The cases take turns and each keeps its fastest of ``--iters``
runs (timeit's habit), so load from other processes hits all of them alike::

    .venv/bin/python -m benchmarks.uncertainty --samples 20 --size 224 --batch 4 --hidden 2048
"""

from __future__ import annotations

import argparse

import torch

from benchmarks import case_rows, fastest, print_rows
from hgloc.inference.dropout import mc_dropout_forward
from hgloc.models import model_from_config


def run(
    samples=20, size=224, batch=4, *, hidden=2048, head="spp", iters=3, device="cpu"
) -> list[dict]:
    """Return one row per case: ``case``, ``seconds`` (fastest run), ``ratio`` (to one pass)."""
    import warnings

    dev = torch.device(device)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = model_from_config(
            {
                "name": "hourglasssum-pose",
                "head": head,
                "hidden": hidden,
                "input_size": (size, size),
                "weights": None,
            }
        )
    model = model.to(dev).eval()
    x = torch.randn(batch, 3, size, size, generator=torch.Generator().manual_seed(0)).to(dev)

    def plain():
        with torch.no_grad():
            model(x)

    cases = {
        "one forward pass (baseline)": plain,
        f"MC dropout, {samples} samples, shared features (default)": lambda: mc_dropout_forward(
            model, x, samples, share="features"
        ),
        f"MC dropout, {samples} samples, images repeated": lambda: mc_dropout_forward(
            model, x, samples, share="input"
        ),
    }
    best = fastest(cases, iters, dev)
    return case_rows(best, batch, "one forward pass (baseline)", ratio="cost")


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=20)
    p.add_argument("--size", type=int, default=224, help="crop size of the model's input")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--hidden", type=int, default=2048, help="regressor width (the demo: 256)")
    p.add_argument("--head", default="spp", choices=["spp", "conv"])
    p.add_argument("--iters", type=int, default=3)
    p.add_argument("--device", default="cpu")
    a = p.parse_args(argv)
    rows = run(
        a.samples, a.size, a.batch, hidden=a.hidden, head=a.head, iters=a.iters, device=a.device
    )
    print(
        f"hourglasssum-pose head={a.head} hidden={a.hidden}, {a.size}x{a.size}, batch {a.batch}, "
        f"{a.device}, {torch.get_num_threads()} threads, torch {torch.__version__}"
    )
    for r in rows:
        r["ms"] = r["seconds"] * 1000
    print_rows(
        rows,
        [
            ("case", "case", "58s"),
            ("ms", "ms", "10.1f"),
            ("img/s", "images_per_s", "8.1f"),
            ("x one pass", "ratio", "10.2fx"),
        ],
    )
    return rows


if __name__ == "__main__":
    main()
