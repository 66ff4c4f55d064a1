"""``hgloc score``: any method's pose estimates against a ground truth, with one evaluator.

The rules are those of the visual-localization benchmark's evaluator for 7-Scenes and
12-Scenes (tsattler/visloc_pseudo_gt_limitations), so that an hgloc run and published
estimates (hloc, DSAC*, Active Search) are scored the same way:

- poses are compared camera-to-world: the translation error is the distance of the camera
  centres (the data's units: metres for 7-Scenes), the rotation error the angle of
  ``R_est R_true^T`` in degrees;
- the "pose error" of a frame is ``max(rotation error in degrees, translation error in
  centimetres)``, and the benchmark's number is the fraction of frames whose pose error is
  strictly below ``threshold`` (5: under 5 cm and under 5 deg; ``errors < threshold``, as
  its ``evaluate_estimates.py``);
- every frame of the truth counts: a frame without an estimate has an infinite error (it is
  a failure, never dropped), so it lowers every recall and can raise the medians;
- estimates of frames the truth does not hold are reported (``extra``) and not scored;
- every frame is scored (the benchmark's script samples 1,000 per scene by default: compare
  with its ``--error_max_images -1``).

The truth is a pose file, a folder of ``<scene>_test.txt`` pose files (``apt1_kitchen_test.txt``:
the scene is the name before the last ``_``), or a dataset folder read by
:func:`hgloc.evaluation.truth.dataset_truth` (a prepared dataset, a 7-Scenes or 12-Scenes
folder; its docstring says whose camera each gives). With several scenes, an estimate file
``<scene>_<method>.txt`` is scored against its scene (``-`` and ``_`` alike: ``apt1-kitchen``
is ``apt1_kitchen``), or else against the scene a folder of its path is named after.

Inputs (:mod:`hgloc.evaluation.score_inputs`, which says how names are matched): each is
read once, streamed and bounded, in its own convention; an ambiguous one is refused without
``--convention``. Refused too: an empty truth, the same estimates twice, estimates named for
another scene than the truth's, a camera centre beyond 10 km. ``--json`` and ``--plot``
(``.png`` or ``.pdf``) are checked before any work and replace only what hgloc recorded writing.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from hgloc.core.errors import DataError, HglocError
from hgloc.core.options import option
from hgloc.core.ownership import check_owned, record_outputs, write_recorded
from hgloc.data.readers.fields import check_position
from hgloc.data.readers.pgt import POSE_SOURCES
from hgloc.data.readers.posefile import CONVENTIONS
from hgloc.evaluation.score_inputs import (
    check_scene_names,
    match_scene,
    method_of,
    normalise_name,
    read_input,
    same_file,
    truth_scene,
)
from hgloc.evaluation.truth import dataset_truth
from hgloc.metrics import pose_errors
from hgloc.reporting.plots import recall_curves_plot

__all__ = [
    "RECALL_THRESHOLDS",
    "ScoreConfig",
    "check_outputs",
    "run_score",
    "score",
    "score_frames",
    "score_table",
]

#: (centimetres, degrees) pairs whose joint recall is reported (the benchmark's).
RECALL_THRESHOLDS: tuple[tuple[float, float], ...] = ((5.0, 5.0), (10.0, 10.0), (25.0, 2.0))

_WHAT = "a file hgloc score wrote"


def score_frames(estimates: dict, truth: dict, *, threshold: float = 5.0, units_cm: float = 100.0):
    """Return the numbers of one method on one scene (a dict; see the module docstring).

    ``estimates`` and ``truth`` map names to camera-to-world ``(q, t)``; ``units_cm`` is
    centimetres per unit of the poses (100 for metres). A recall counts the frames whose
    errors are strictly below its thresholds (the benchmark's ``errors < threshold``).

    Args:
        estimates: the method's poses, ``{name: (q, t)}``: ``q`` ``(w, x, y, z)``, ``t`` the
            camera centre, camera-to-world.
        truth: the true poses of the scene's test frames, the same way; its names are the
            frames scored.
        threshold: the pose-error recall's threshold: under this many cm and degrees.
        units_cm: centimetres per unit of the poses (100 for metres).
    """
    names = sorted(truth)
    missing = [n for n in names if n not in estimates]
    extra = sorted(n for n in estimates if n not in truth)
    t_err = np.full(len(names), math.inf)
    r_err = np.full(len(names), math.inf)
    have = [i for i, n in enumerate(names) if n in estimates]
    if have:
        q_p = torch.tensor([estimates[names[i]][0] for i in have], dtype=torch.float64)
        t_p = torch.tensor([estimates[names[i]][1] for i in have], dtype=torch.float64)
        q_t = torch.tensor([truth[names[i]][0] for i in have], dtype=torch.float64)
        t_t = torch.tensor([truth[names[i]][1] for i in have], dtype=torch.float64)
        te, re_ = pose_errors(q_p, t_p, q_t, t_t)
        t_err[have], r_err[have] = te.numpy(), re_.numpy()
    t_cm = t_err * units_cm
    pose_err = np.maximum(t_cm, r_err)
    n = max(len(names), 1)
    recalls = {
        f"{cm:g}cm_{deg:g}deg": float(np.sum((t_cm < cm) & (r_err < deg)) / n)
        for cm, deg in RECALL_THRESHOLDS
    }
    return {
        "frames": len(names),
        "scored": len(have),
        "missing": len(missing),
        "extra": len(extra),
        "missing_names": missing,
        "extra_names": extra,
        "median_translation_cm": _median(t_cm),
        "median_rotation_deg": _median(r_err),
        "recall": recalls,
        "threshold": threshold,
        "pose_error_recall": float(np.sum(pose_err < threshold) / n),
        "pose_errors": pose_err.tolist(),
    }


def _median(x: np.ndarray) -> float:
    return float(np.median(x)) if len(x) else math.nan


@dataclasses.dataclass(frozen=True)
class ScoreConfig:
    """``hgloc score``'s options."""

    truth: str = option(
        help="the ground truth: a pose file (<scene>_test.txt: the scene is the name before "
        "the last '_'); a folder of such files; a prepared dataset (a scene folder with "
        "manifest.json, or the 'hgloc prepare' --out folder: its test split's poses of "
        "--pose-source); a 7-Scenes scene folder or root (TestSplit.txt and pose.txt files: "
        "the Kinect depth camera's poses, which hgloc trains on and eval's estimates.txt "
        "holds; the RGB camera's with --pose-source dslam); or a 12-Scenes room, apartment or "
        "root (its pose.txt files). With several scenes, each estimate is scored against the "
        "scene its file name (<scene>_<method>.txt) or else one of its folders is named after "
        "('-' and '_' alike)"
    )
    estimates: tuple[str, ...] = option(
        (),
        positional=True,
        nargs="+",
        metavar="ESTIMATES",
        help="pose files of the methods to score (<scene>_<method>.txt, or any pose file "
        "'hgloc localize' or 'hgloc eval' writes)",
    )
    convention: str | None = option(
        None,
        choices=CONVENTIONS,
        help="what the estimates' pose lists hold when the file does not say: a file with "
        "hgloc's '# hgloc pose list' header (predictions.txt, 'hgloc localize --format poses'), "
        "CSV and JSON lines say it themselves; without this option a headerless list is "
        "world_to_cam when every name is the benchmark's (seq-XX/frame-XXXXXX.color.png), "
        "else refused",
    )
    truth_convention: str | None = option(
        None, choices=CONVENTIONS, help="what the truth's pose lists hold (as --convention)"
    )
    pose_source: str | None = option(
        None,
        choices=POSE_SOURCES,
        help="the pose set of a dataset --truth: of a prepared one, one of its manifest's "
        "pose_sources (default: its first, what 'hgloc train' trains on by default); of a "
        "7-Scenes folder, original (default: pose.txt, the depth camera) or dslam (pose.txt "
        "moved to the RGB camera by the Kinect depth-to-RGB calibration, as the pGT dslam "
        "files); a 12-Scenes folder has original only; not for pose files",
    )
    threshold: float = option(
        5.0, help="pose-error recall threshold: under N cm and under N degrees (finite, > 0)"
    )
    units_cm: float = option(
        100.0, help="centimetres per unit of the poses (metres: 100; finite, > 0)"
    )
    plot: str | None = option(
        None, help="write the cumulative pose-error curves to this .png or .pdf file"
    )
    json: str | None = option(None, help="write every number printed to this JSON file")

    def __post_init__(self):
        """Check ``threshold``, ``units_cm`` and the ``plot`` and ``json`` paths.

        Raises:
            ValueError: a threshold or unit that is not a finite number above 0, a ``plot``
                not ending in ``.png`` or ``.pdf``, or ``plot`` and ``json`` the same file.
        """
        for flag, value in (("--threshold", self.threshold), ("--units-cm", self.units_cm)):
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{flag} must be a number, got {value!r}")
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{flag} must be a finite number above 0, got {value!r}")
        if self.plot is not None and Path(self.plot).suffix.lower() not in (".png", ".pdf"):
            raise ValueError(
                f"--plot {self.plot}: must end in .png or .pdf (the figure's format), "
                f"not {Path(self.plot).suffix or 'no suffix'!r}"
            )
        if self.plot is not None and self.json is not None and Path(self.plot) == Path(self.json):
            raise ValueError(f"--plot and --json name the same file {self.plot}")


def _truths(config: ScoreConfig) -> tuple[dict[str, dict], bool]:
    """Return ``({scene: truth}, by_name)``: the truths, and how estimates find their scene.

    ``by_name`` when estimates pick their scene by name (a folder of pose files, a dataset of
    several scenes), else every estimate is scored against the one scene.
    """
    root = Path(config.truth)
    is_dir = root.is_dir()
    files = sorted(root.glob("*_test.txt")) if is_dir else [root] if root.exists() else []
    if files:
        if config.pose_source is not None:
            raise DataError(
                f"{root}: --pose-source {config.pose_source} picks a pose set of a prepared "
                "dataset or a 7-Scenes folder; a pose file holds one (pass that set's file)"
            )
        truths = {}
        for f in files:
            truths[truth_scene(f)], _ = read_input(
                f, config.truth_convention, units_cm=config.units_cm
            )
            if not truths[truth_scene(f)]:
                raise DataError(f"{f}: the ground truth holds no pose (nothing to score against)")
        return truths, is_dir
    found = dataset_truth(root, config.pose_source) if is_dir else None
    if found is None:
        raise DataError(
            f"{root}: ground truth not found (a pose file, a folder of <scene>_test.txt files, "
            "a prepared dataset, a 7-Scenes scene or root, or a 12-Scenes room or root)"
        )
    truths = {scene: {normalise_name(k): v for k, v in t.items()} for scene, t in found.items()}
    for scene, truth in truths.items():
        if not truth:
            raise DataError(f"{root}: scene {scene!r} has no test frame (nothing to score against)")
        for name, (_, t) in truth.items():
            check_position([v * config.units_cm / 100.0 for v in t], f"{root}: {scene} {name}")
    return truths, len(truths) > 1


def _estimates(config: ScoreConfig, truths: dict, by_name: bool):
    """Yield ``(path, scene, estimates)`` of each estimate file, read once each."""
    seen: dict[str, Path] = {}
    for est in map(Path, config.estimates):
        scene = match_scene(est, truths) if by_name else next(iter(truths))
        if scene is None:
            raise DataError(
                f"{est}: no ground truth for scene {est.stem.split('_', 1)[0]!r} in "
                f"{config.truth} (have: {', '.join(sorted(truths))}; name the file "
                "<scene>_<method>.txt)"
            )
        poses, rows = read_input(est, config.convention, units_cm=config.units_cm)
        first = seen.setdefault(rows.digest, est)
        if first is not est:
            same = "is the same file as" if same_file(first, est) else "holds the same poses as"
            raise DataError(f"{est}: {same} {first}; give each method's estimates once")
        check_scene_names(est, rows, scene)
        yield est, scene, poses


def score(config: ScoreConfig) -> list[dict]:
    """Score every estimate file of ``config``; return one row per (method, scene).

    A row is :func:`score_frames`'s numbers with ``method``, ``scene`` and ``file``. Two files
    of one method and scene have the folders that tell them apart added to ``method``.

    Args:
        config: the truth, the estimate files and how to read and score them.

    Raises:
        DataError: a file that cannot be read (each is read once), an empty truth, an
            estimate whose scene has no truth or whose names are another scene's, the same
            estimates given twice, a camera centre beyond 10 km.
    """
    if not config.estimates:
        raise DataError("hgloc score needs at least one estimates file")
    truths, by_name = _truths(config)
    rows = []
    for est, scene, poses in _estimates(config, truths, by_name):
        numbers = score_frames(
            poses, truths[scene], threshold=config.threshold, units_cm=config.units_cm
        )
        rows.append({"method": method_of(est, scene), "scene": scene, "file": str(est), **numbers})
    _disambiguate(rows)
    return rows


def _disambiguate(rows: list[dict]) -> None:
    # Two files of one method and scene (e.g. estimates/dslam/... and estimates/sfm/...):
    # their labels get the folders that tell them apart, so averages never mix them.
    seen: dict[tuple, list[dict]] = {}
    for r in rows:
        seen.setdefault((r["method"], r["scene"]), []).append(r)
    clashes = [group for group in seen.values() if len(group) > 1]
    if not clashes:
        return
    parents = [Path(r["file"]).resolve().parent.parts for r in rows]
    common = 0
    while all(len(p) > common for p in parents) and len({p[common] for p in parents}) == 1:
        common += 1
    for r, parts in zip(rows, parents):
        r["method"] = f"{r['method']} ({'/'.join(parts[common:]) or '.'})"


def _average(rows: Sequence[dict]) -> list[dict]:
    out = []
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        if len(mine) < 2:
            continue
        avg = {"method": method, "scene": "average"}
        for key in ("frames", "scored", "missing", "extra"):
            avg[key] = sum(r[key] for r in mine)
        for key in ("median_translation_cm", "median_rotation_deg", "pose_error_recall"):
            avg[key] = float(np.mean([r[key] for r in mine]))
        avg["recall"] = {
            k: float(np.mean([r["recall"][k] for r in mine])) for k in mine[0]["recall"]
        }
        avg["threshold"] = mine[0]["threshold"]
        out.append(avg)
    return out


def score_table(rows: Sequence[dict]) -> str:
    """Return the markdown table ``hgloc score`` prints (rows and per-method averages).

    Args:
        rows: :func:`score`'s rows; a method with rows on several scenes gets an ``average``
            row (the sums of the counts, the means of the medians and recalls).
    """
    keys = [f"{cm:g}cm_{deg:g}deg" for cm, deg in RECALL_THRESHOLDS]
    thr = rows[0]["threshold"] if rows else 5.0
    head = ["method", "scene", "frames", "scored", "missing", "extra", "median cm", "median deg"]
    head += [k.replace("cm_", " cm / ").replace("deg", " deg") for k in keys]
    head += [f"pose error < {thr:g}"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in [*rows, *_average(rows)]:
        cells = [
            r["method"],
            r["scene"],
            str(r["frames"]),
            str(r["scored"]),
            str(r["missing"]),
            str(r["extra"]),
            f"{r['median_translation_cm']:.1f}",
            f"{r['median_rotation_deg']:.2f}",
        ]
        cells += [f"{100 * r['recall'][k]:.1f}%" for k in keys]
        cells += [f"{100 * r['pose_error_recall']:.1f}%"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def check_outputs(config: ScoreConfig) -> list[Path]:
    """Check, before any work, that ``--json`` and ``--plot`` may be written; return them.

    Each must be in an existing folder, must not be one of the inputs, and may replace only
    a file hgloc recorded writing there (:func:`hgloc.core.ownership.check_owned`).

    Args:
        config: its ``json`` and ``plot`` (either None: not written) and the inputs.

    Raises:
        HglocError: naming the path and why it is refused.
    """
    targets = [(f, Path(v)) for f, v in (("--json", config.json), ("--plot", config.plot)) if v]
    for flag, path in targets:
        parent = path.parent
        if not parent.is_dir():
            why = "is not a folder" if parent.exists() else "does not exist (create it first)"
            raise HglocError(f"{flag} {path}: its folder {parent} {why}")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise HglocError(f"{flag} {path}: its folder {parent} is not writable")
        for source in (*config.estimates, config.truth):
            if path.exists() and same_file(path, Path(source)):
                raise HglocError(f"{flag} {path}: is an input ({source}); refusing to replace it")
    check_owned([p for _, p in targets], what=_WHAT, hint="choose another --json/--plot path")
    return [p for _, p in targets]


def run_score(config: ScoreConfig) -> list[dict]:
    """``hgloc score``: print the table, write ``--json`` and ``--plot``; return the rows.

    The outputs are checked before anything is read (:func:`check_outputs`), and recorded in
    their folders' records of hgloc's outputs once written.

    Args:
        config: ``hgloc score``'s options.

    Raises:
        DataError: as :func:`score`.
        HglocError: as :func:`check_outputs`.
    """
    check_outputs(config)
    rows = score(config)
    print(score_table(rows), end="")
    for r in rows:
        if r["missing"]:
            shown = ", ".join(r["missing_names"][:5]) + (" ..." if r["missing"] > 5 else "")
            print(
                f"{r['method']} ({r['scene']}): {r['missing']} frame(s) without an estimate "
                f"(counted as failures): {shown}"
            )
        if r["extra"]:
            print(
                f"{r['method']} ({r['scene']}): {r['extra']} estimate(s) of frames the truth "
                "does not hold (not scored)"
            )
    if config.plot:
        curves = {f"{r['method']} ({r['scene']})": r["pose_errors"] for r in rows}
        recall_curves_plot(Path(config.plot), curves, xlabel="pose error: max(cm, deg)")
        record_outputs([Path(config.plot)])
    if config.json:
        report = {
            "written_by": "hgloc score",
            "rows": [{k: v for k, v in r.items() if k != "pose_errors"} for r in rows],
            "average": _average(rows),
        }
        text = json.dumps(report, indent=2) + "\n"
        write_recorded(Path(config.json), lambda p: p.write_text(text), what=_WHAT)
    return rows
