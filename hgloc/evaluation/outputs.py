"""The files ``hgloc eval`` writes, their writers, and the recognisers of their formats.

:func:`hgloc.evaluation.evaluate.evaluate` writes into its output folder (docs/outputs.md):

- ``summary.json`` (:func:`write_summary`),
- ``errors.csv``: per-frame errors and poses (:func:`write_errors`),
- ``predictions.txt``: the predicted poses as a pose list of :mod:`hgloc.data.readers.posefile`, named
  like the 7-Scenes files (:func:`write_predictions`, :func:`frame_name`),
- ``estimates.txt``: the same poses world-to-camera (the visual-localization benchmark's format),
- the plots of :func:`hgloc.reporting.plots.eval_plots`.

Which of them may be replaced is decided by the folder's record of what hgloc wrote
(:mod:`hgloc.core.ownership`, ``.hgloc-outputs.json``), never by their content: a published
``chess_hloc.txt`` copied in as ``estimates.txt`` is a valid pose list, and is refused. Every
writer here records its file; :func:`output_files` lists them all and :func:`check_outputs`
checks, before any work, that evaluating into a folder replaces none that hgloc did not write.
The recognisers (:func:`is_our_summary`, :func:`is_our_errors_csv`, :func:`is_our_pose_list`)
tell the formats apart for readers (``localize --output``), not ownership.
"""

from __future__ import annotations

import csv
import json
import warnings
from pathlib import Path

import torch

from hgloc.core.atomic import ensure_dir
from hgloc.core.errors import HglocError
from hgloc.core.ownership import check_owned, record_outputs, write_recorded
from hgloc.data.readers.formats import DEFAULT_FORMAT, find_format
from hgloc.data.readers.posefile import read_poses, write_poses
from hgloc.data.readers.sevenscenes.layout import frame_stem, sequence_dirname
from hgloc.metrics import pose_errors

__all__ = [
    "CSV_HEADER",
    "REFINE_COLUMNS",
    "SPREAD_COLUMNS",
    "WHAT",
    "check_outputs",
    "frame_name",
    "is_our_errors_csv",
    "is_our_pose_list",
    "is_our_summary",
    "output_files",
    "write_errors",
    "write_predictions",
    "write_summary",
]

#: The first columns of ``errors.csv`` (the predicted and true poses follow).
CSV_HEADER = ("seq", "frame", "translation_error_m", "rotation_error_deg")
#: The last columns of ``errors.csv`` with Monte Carlo dropout (``--samples``).
SPREAD_COLUMNS = ("translation_spread_m", "rotation_spread_deg")
#: errors.csv's further columns with ``--refine``: the network's errors and pose, and what
#: refinement did (``accepted`` or why the network's pose was kept; its PnP inliers).
REFINE_COLUMNS = (
    "network_translation_error_m",
    "network_rotation_error_deg",
    "refinement",
    "inliers",
    *(f"q_network_{c}" for c in "wxyz"),
    *(f"t_network_{c}" for c in "xyz"),
)


# -- recognisers: what may be replaced -------------------------------------------------------


def _head(path, n: int = 4096) -> bytes:
    try:
        with open(path, "rb") as fh:
            return fh.read(n)
    except OSError:
        return b""


def is_our_summary(path) -> bool:
    """Whether ``path`` is a ``summary.json`` hgloc wrote: a JSON object with ``scene``, ``frames``.

    Args:
        path: the file to look at (a missing or unreadable one is not).
    """
    path = Path(path)
    try:
        if path.stat().st_size > 64 << 20 or not _head(path, 64).lstrip().startswith(b"{"):
            return False
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and "scene" in data and "frames" in data


def is_our_errors_csv(path) -> bool:
    """Whether ``path`` is an ``errors.csv`` that hgloc wrote (its header).

    Args:
        path: the file to look at (a missing or unreadable one is not).
    """
    return _head(path, 256).startswith(",".join(CSV_HEADER).encode() + b",")


def is_our_pose_list(path) -> bool:
    """Whether ``path`` is an empty file or a pose list that ``read_poses`` accepts.

    The reader is :func:`hgloc.data.readers.posefile.read_poses` (``format="txt"``).

    Args:
        path: the file to look at (a missing or unreadable one is not).
    """
    path = Path(path)
    try:
        if path.stat().st_size == 0:
            return True
        if path.stat().st_size > 256 << 20 or b"\0" in _head(path):
            return False
        read_poses(path, format="txt")
    except (OSError, HglocError, ValueError):
        return False
    return True


#: What the refusals call eval's files.
WHAT = "a file hgloc eval wrote"


def output_files(samples: int = 0, refine: bool = False) -> tuple[str, ...]:
    """Return the names of the files :func:`hgloc.evaluation.evaluate.evaluate` writes.

    Args:
        samples: the Monte Carlo dropout passes (``--samples``); non-zero adds
            ``uncertainty.png``.
        refine: with ``--refine``, which adds ``estimates_network.txt``.
    """
    files = (
        "summary.json",
        "errors.csv",
        "predictions.txt",
        "estimates.txt",
        "cdf.png",
        "hist.png",
        "trajectory.png",
        "errors_over_time.png",
    )
    files = (*files, "uncertainty.png") if samples else files
    return (*files, "estimates_network.txt") if refine else files


def check_outputs(out, samples: int = 0, refine: bool = False) -> None:
    """Check, before any work, that evaluating into folder ``out`` replaces only hgloc's files.

    A file replaced must be listed unchanged in the folder's record
    (:func:`hgloc.core.ownership.check_owned`); a folder written by an older hgloc has no record.

    Args:
        out: the output folder (need not exist yet).
        samples: the Monte Carlo dropout passes, as :func:`output_files`.
        refine: with ``--refine``, as :func:`output_files`.

    Raises:
        HglocError: ``out`` cannot be a folder (a file is in the way, no permission), or
            files it would write exist that hgloc did not write (naming every one of them).
    """
    out = Path(out)
    ensure_dir(out, "--out folder", create=False)
    check_owned([out / name for name in output_files(samples, refine)], what=WHAT)


# -- writers ---------------------------------------------------------------------------------


def write_summary(path: Path, summary: dict) -> None:
    """Write ``summary.json`` atomically and record it (refusing a file hgloc did not write).

    Args:
        path: the file to write (``OUT/summary.json``).
        summary: the summary, JSON-serialisable (written indented, ending in a newline).
    """
    text = json.dumps(summary, indent=2) + "\n"
    write_recorded(path, lambda p: p.write_text(text), what=WHAT)


def write_errors(path: Path, pred: dict, t_err, r_err) -> None:
    """Write ``errors.csv``: per frame its errors, predicted and true poses (and spreads).

    ``pred`` is what :func:`hgloc.evaluation.predict.predict` returns; the spread columns
    (:data:`SPREAD_COLUMNS`) are written when it holds ``t_spread_m``. Recorded as hgloc's;
    an existing file hgloc did not write is refused.

    Args:
        path: the file to write (``OUT/errors.csv``).
        pred: the predictions, as :func:`hgloc.evaluation.predict.predict` returns them.
        t_err: the per-frame translation errors ``(N,)``, metres.
        r_err: the per-frame rotation errors ``(N,)``, degrees.
    """
    spread = "t_spread_m" in pred
    network = _network_columns(pred) if "q_network" in pred else None

    def write(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(
                list(CSV_HEADER)
                + [f"q_pred_{c}" for c in "wxyz"]
                + [f"t_pred_{c}" for c in "xyz"]
                + [f"q_true_{c}" for c in "wxyz"]
                + [f"t_true_{c}" for c in "xyz"]
                + (list(SPREAD_COLUMNS) if spread else [])
                + (list(REFINE_COLUMNS) if network else [])
            )
            for i in range(len(t_err)):
                row = [
                    int(pred["seq"][i]),
                    int(pred["frame"][i]),
                    f"{float(t_err[i]):.6f}",
                    f"{float(r_err[i]):.6f}",
                ]
                for k in ("q_pred", "t_pred", "q_true", "t_true"):
                    row += [f"{float(v):.7f}" for v in pred[k][i]]
                if spread:
                    row += [
                        f"{float(pred['t_spread_m'][i]):.6f}",
                        f"{float(pred['r_spread_deg'][i]):.6f}",
                    ]
                if network:
                    row += network[i]
                w.writerow(row)

    write_recorded(path, write, what=WHAT)


def _network_columns(pred: dict) -> list[list[str]]:
    """Per frame the :data:`REFINE_COLUMNS` of a refined prediction."""
    t_net, r_net = pose_errors(pred["q_network"], pred["t_network"], pred["q_true"], pred["t_true"])
    rows = []
    for i, res in enumerate(pred["refined"]):
        rows.append(
            [
                f"{float(t_net[i]):.6f}",
                f"{float(r_net[i]):.6f}",
                "no pose" if res is None else res.reason,
                "0" if res is None else str(res.inliers),
                *(f"{float(v):.7f}" for v in pred["q_network"][i]),
                *(f"{float(v):.7f}" for v in pred["t_network"][i]),
            ]
        )
    return rows


def frame_name(seq: int, frame: int, dataset: str = DEFAULT_FORMAT) -> str:
    """Return the benchmark's name of a frame, the name ``estimates.txt`` gives it.

    ``seq-XX/frame-XXXXXX.color.png`` for 7-Scenes and every dataset whose descriptor has no
    ``frame_name``; ``data/frame-XXXXXX.color.jpg`` for ``dataset="12scenes"`` (its frames are
    numbered over the whole room).

    Args:
        seq: the sequence number (7-Scenes' ``seq-XX``; unused for 12-Scenes).
        frame: the frame number within the sequence (12-Scenes: within the room).
        dataset: the dataset format's name, as the manifest's ``dataset``.
    """
    fmt = find_format(dataset)
    if fmt is not None and fmt.frame_name is not None:
        return fmt.frame_name(int(seq), int(frame))
    return f"{sequence_dirname(int(seq))}/{frame_stem(int(frame))}.color.png"


def write_predictions(
    path: Path,
    pred: dict,
    convention: str = "cam_to_world",
    *,
    warn: bool = True,
    dataset: str = DEFAULT_FORMAT,
) -> int:
    """Write the finite predicted poses as a pose list; return the number of poses written.

    ``predictions.txt`` is camera-to-world (hgloc's convention); ``estimates.txt`` is the same
    poses world-to-camera (``convention="world_to_cam"``), the visual-localization benchmark's
    format, ready for ``hgloc score`` or that benchmark's own evaluator. Names are
    :func:`frame_name`'s for ``dataset`` (the manifest's): ``seq-XX/frame-XXXXXX.color.png``,
    for 12-Scenes ``data/frame-XXXXXX.color.jpg``. Frames without a finite predicted pose are left out,
    with a warning (attributed to the caller of :func:`hgloc.evaluation.evaluate.evaluate`)
    unless ``warn`` is false (the second file of the same poses).

    Args:
        path: the file to write (``predictions.txt``, ``estimates.txt``); recorded as hgloc's,
            an existing file hgloc did not write is refused.
        pred: the predictions, as :func:`hgloc.evaluation.predict.predict` returns them (its
            ``q_pred``, ``t_pred``, ``seq`` and ``frame`` are written).
        convention: ``"cam_to_world"`` (hgloc's) or ``"world_to_cam"`` (the benchmark's).
        warn: warn about frames left out.
        dataset: the dataset format's name, which names the frames (:func:`frame_name`).
    """
    q, t = pred["q_pred"], pred["t_pred"]
    ok = torch.isfinite(q).all(-1) & torch.isfinite(t).all(-1)
    if warn and not bool(ok.all()):
        warnings.warn(
            f"{path}: {int((~ok).sum())} frame(s) without a finite predicted pose are left out",
            stacklevel=3,
        )
    records = [
        {
            "image": frame_name(pred["seq"][i], pred["frame"][i], dataset),
            "q": q[i].tolist(),
            "t": t[i].tolist(),
        }
        for i in torch.nonzero(ok).flatten().tolist()
    ]
    check_owned([path], what=WHAT)
    written = write_poses(path, records, convention, "txt")
    record_outputs([path])
    return written
