"""hgloc's benchmarks: scripts that time a case against a baseline run beside it.

The helpers here are what the scripts share: timing cases in turns (:func:`fastest`),
their rows (:func:`case_rows`, :func:`print_rows`) and writing a JSON report (:func:`write_json_report`).
"""


def write_json_report(path, report: dict) -> None:
    """Write a benchmark's JSON report to ``path`` (folders created) and say where."""
    import json
    from pathlib import Path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {path}")


def fastest(cases: dict, iters: int, device=None) -> dict:
    """Return each case's fastest of ``iters`` runs, in seconds, after one warm-up run each.

    ``cases``: name -> a function of no arguments. The cases take turns (timeit's habit),
    so load from other processes hits all of them alike; on a CUDA ``device`` each run is
    timed between two synchronisations.
    """
    import time

    import torch

    def sync():
        if device is not None and torch.device(device).type == "cuda":
            torch.cuda.synchronize(device)

    for fn in cases.values():
        fn()
    best = dict.fromkeys(cases, float("inf"))
    for _ in range(iters):
        for name, fn in cases.items():
            sync()
            t0 = time.perf_counter()
            fn()
            sync()
            best[name] = min(best[name], time.perf_counter() - t0)
    return best


def case_rows(best: dict, batch: int, baseline: str, *, ratio: str = "speedup") -> list[dict]:
    """Rows of :func:`fastest`'s times: ``case``, ``seconds``, ``images_per_s``, ``ratio``.

    ``ratio="speedup"``: the baseline's time over the case's (higher is faster);
    ``ratio="cost"``: the case's time over the baseline's (a multiple of its work).
    """
    base = best[baseline]
    return [
        {
            "case": k,
            "seconds": v,
            "images_per_s": batch / v,
            "ratio": base / v if ratio == "speedup" else v / base,
        }
        for k, v in best.items()
    ]


def print_rows(rows: list[dict], columns: list[tuple[str, str, str]]) -> None:
    """Print ``rows`` as a table; ``columns``: (heading, key, format spec, e.g. ``"9.1f"``).

    The first column is left-aligned text, the others right-aligned; a spec ending in ``x``
    prints a ratio (``"7.2fx"``: ``   1.25x``).
    """
    import re

    def width(spec: str) -> int:
        digits = re.match(r"\D*(\d*)", spec).group(1)
        return int(digits or 0) + spec.endswith("x")

    print(
        " ".join(
            f"{h:{width(s)}s}" if i == 0 else f"{h:>{width(s)}s}"
            for i, (h, _, s) in enumerate(columns)
        )
    )
    for r in rows:
        print(
            " ".join(
                f"{r[k]:{s[:-1]}}x" if s.endswith("x") else f"{r[k]:{s}}" for _, k, s in columns
            )
        )
