"""``hgloc score``: any method's pose estimates against a ground truth, with one evaluator.

The rules are those of the visual-localization benchmark's evaluator for 7-Scenes and
12-Scenes (tsattler/visloc_pseudo_gt_limitations), so that an hgloc run and published
estimates (hloc, DSAC*, Active Search) are scored the same way:

- poses are compared camera-to-world: the translation error is the distance of the camera
  centres (the data's units: metres for 7-Scenes), the rotation error the angle of
  ``R_est R_true^T`` in degrees;
- the "pose error" of a frame is ``max(rotation error in degrees, translation error in
  centimetres)``, and the benchmark's number is the fraction of frames whose pose error is at
  most ``threshold`` (5: 5 cm and 5 deg);
- every frame of the truth counts: a frame without an estimate has an infinite error (it is
  a failure, never dropped), so it lowers every recall and can raise the medians;
- estimates of frames the truth does not hold are reported (``extra``) and not scored;
- every frame is scored (the benchmark's script samples 1,000 per scene by default: compare
  with its ``--error_max_images -1``).

Names are matched as the benchmark writes them, ``seq-03/frame-000844.color.png`` (12-Scenes:
``data/frame-000178.color.jpg``); hgloc's own names (``seq-03/frame-000844``, or with a scene
folder in front) are accepted for the same frame.

The truth is a pose file, a folder of ``<scene>_test.txt`` pose files (``apt1_kitchen_test.txt``:
the scene is the name before the last ``_``), or a dataset folder read by
:func:`hgloc.evaluation.truth.dataset_truth` (a prepared dataset, a 7-Scenes or 12-Scenes
folder; its docstring says whose camera each gives). With several scenes, an estimate file
``<scene>_<method>.txt`` is scored against its scene (``-`` and ``_`` alike: ``apt1-kitchen``
is ``apt1_kitchen``), or else against the scene a folder of its path is named after.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from hgloc.atomic import atomic_write
from hgloc.data.readers.pgt import POSE_SOURCES
from hgloc.data.readers.posefile import CONVENTIONS, read_poses
from hgloc.errors import DataError
from hgloc.evaluation.truth import dataset_truth
from hgloc.metrics import pose_errors
from hgloc.options import option
from hgloc.reporting.plots import recall_curves_plot

__all__ = [
    "RECALL_THRESHOLDS",
    "ScoreConfig",
    "normalise_name",
    "read_estimates",
    "run_score",
    "score",
    "score_frames",
    "score_table",
]

#: (centimetres, degrees) pairs whose joint recall is reported (the benchmark's).
RECALL_THRESHOLDS: tuple[tuple[float, float], ...] = ((5.0, 5.0), (10.0, 10.0), (25.0, 2.0))

_FRAME_NAME = re.compile(r"(seq-\d+)/(frame-\d+)(?:\.color\.png)?$")
_TWELVE_NAME = re.compile(r"(?:^|/)data/(frame-\d+)(?:\.color\.jpg)?$")


def normalise_name(name: str) -> str:
    """Return the benchmark's name of a frame: ``seq-XX/frame-XXXXXX.color.png`` (7-Scenes),
    ``data/frame-XXXXXX.color.jpg`` (12-Scenes).

    ``seq-03/frame-000844``, ``chess/seq-03/frame-000844.color.png`` and the benchmark's own
    name all give ``seq-03/frame-000844.color.png``; ``data/frame-000178``,
    ``apt1/kitchen/data/frame-000178.color.jpg`` and ``data/frame-000178.color.jpg`` give
    ``data/frame-000178.color.jpg``. A name of another shape is returned as it is (stripped
    of a leading ``./``).
    """
    name = name.strip().replace("\\", "/")
    while name.startswith("./"):
        name = name[2:]
    m = _FRAME_NAME.search(name)
    if m:
        return f"{m.group(1)}/{m.group(2)}.color.png"
    m = _TWELVE_NAME.search(name)
    return f"data/{m.group(1)}.color.jpg" if m else name


def read_estimates(path, convention: str = "world_to_cam") -> dict[str, tuple[list, list]]:
    """Return ``{benchmark name: (q wxyz, t)}`` camera-to-world of a pose file.

    The file is any format :func:`hgloc.data.readers.posefile.read_poses` reads (``hgloc
    localize``'s text, CSV and JSON lines, ``hgloc eval``'s ``predictions.txt``), and the
    benchmark's lists ``name qw qx qy qz tx ty tz [f ...]``, of which the first eight columns
    are read (the ninth is the focal length of the ground-truth files). ``convention`` is
    what a text file holds; JSON lines are always camera-to-world (what ``hgloc localize``
    writes).

    Raises:
        DataError: the reader's errors (``file:line: what``), or two names of one frame.
    """
    path = Path(path)
    names, q, t = _read_any(path, convention)
    out: dict[str, tuple[list, list]] = {}
    for name, qi, ti in zip(names, q.tolist(), t.tolist()):
        key = normalise_name(name)
        if key in out:
            raise DataError(f"{path}: two poses for frame {key!r} (names differ only in form)")
        out[key] = (qi, ti)
    return out


def _read_any(path: Path, convention: str):
    try:
        head = path.read_text(encoding="utf-8-sig", errors="replace").lstrip()[:1]
    except OSError as err:
        raise DataError(f"{path}: cannot read: {err.strerror or err}") from None
    if head == "{":
        return read_poses(path, "cam_to_world", "jsonl")
    # The benchmark's ground-truth lists carry the focal length as a ninth column, and some
    # published estimates (DSAC*) two more values; its evaluator reads the first eight.
    return read_poses(path, convention, extra_columns=True)


def score_frames(estimates: dict, truth: dict, *, threshold: float = 5.0, units_cm: float = 100.0):
    """Return the numbers of one method on one scene (a dict; see the module docstring).

    ``estimates`` and ``truth`` map names to camera-to-world ``(q, t)``; ``units_cm`` is
    centimetres per unit of the poses (100 for metres).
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
        f"{cm:g}cm_{deg:g}deg": float(np.sum((t_cm <= cm) & (r_err <= deg)) / n)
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
        "pose_error_recall": float(np.sum(pose_err <= threshold) / n),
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
        (), positional=True, nargs="+", metavar="ESTIMATES",
        help="pose files of the methods to score (<scene>_<method>.txt, or any pose file "
        "'hgloc localize' or 'hgloc eval' writes)",
    )  # fmt: skip
    convention: str = option(
        "world_to_cam",
        choices=CONVENTIONS,
        help="what the estimates' text files hold (the benchmark's files: world_to_cam; 'hgloc "
        "eval' predictions.txt and 'hgloc localize' txt: cam_to_world)",
    )
    truth_convention: str = option(
        "world_to_cam", choices=CONVENTIONS, help="what the truth files hold"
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
    threshold: float = option(5.0, help="pose-error recall threshold: N cm and N degrees")
    units_cm: float = option(100.0, help="centimetres per unit of the poses (metres: 100)")
    plot: str | None = option(None, help="write the cumulative pose-error curves to this PNG")
    json: str | None = option(None, help="write every number printed to this JSON file")


def _truth_scene(path: Path) -> str:
    """The scene of a truth file ``<scene>_test.txt``: its name before the last ``_``
    (``apt1_kitchen_test.txt``: ``apt1_kitchen``)."""
    return path.stem.rsplit("_", 1)[0]


def _same_scene(a: str, b: str) -> bool:
    # The benchmark names 12-Scenes rooms apt1_kitchen, hgloc apt1-kitchen.
    return a.replace("-", "_") == b.replace("-", "_")


def _named_for(stem: str, scene: str) -> bool:
    """Whether a file name ``stem`` is ``<scene>`` or ``<scene>_<method>``."""
    return _same_scene(stem[: len(scene)], scene) and stem[len(scene) : len(scene) + 1] in ("", "_")


def _match_scene(path: Path, scenes) -> str | None:
    """The scene of estimate file ``path`` among ``scenes``: the longest one its name starts
    with before a ``_`` (``<scene>_<method>.txt``), else the nearest folder of its path named
    as one (``runs/x/chess/eval/estimates.txt``); ``-`` and ``_`` alike. None: no scene."""
    for scene in sorted(scenes, key=len, reverse=True):
        if _named_for(path.stem, scene):
            return scene
    for part in reversed(path.parent.resolve().parts):
        for scene in scenes:
            if _same_scene(part, scene):
                return scene
    return None


def _method_of(path: Path, scene: str) -> str:
    rest = path.stem[len(scene) + 1 :]
    return rest if rest and _named_for(path.stem, scene) else path.stem


def _truths(config: ScoreConfig) -> tuple[dict[str, dict], bool]:
    """Return ``({scene: truth}, by_name)``: ``by_name`` when estimates pick their scene by
    name (a folder of pose files, a dataset of several scenes), else every estimate is scored
    against the one scene."""
    root = Path(config.truth)
    files = sorted(root.glob("*_test.txt")) if root.is_dir() else [root] if root.is_file() else []
    if files:
        if config.pose_source is not None:
            raise DataError(
                f"{root}: --pose-source {config.pose_source} picks a pose set of a prepared "
                "dataset or a 7-Scenes folder; a pose file holds one (pass that set's file)"
            )
        truths = {_truth_scene(f): read_estimates(f, config.truth_convention) for f in files}
        return truths, root.is_dir()
    found = dataset_truth(root, config.pose_source) if root.is_dir() else None
    if found is None:
        raise DataError(
            f"{root}: ground truth not found (a pose file, a folder of <scene>_test.txt files, "
            "a prepared dataset, a 7-Scenes scene or root, or a 12-Scenes room or root)"
        )
    truths = {scene: {normalise_name(k): v for k, v in t.items()} for scene, t in found.items()}
    return truths, len(truths) > 1


def score(config: ScoreConfig) -> list[dict]:
    """Score every estimate file of ``config``; return one row per (method, scene).

    Raises:
        DataError: a file that cannot be read, or an estimate whose scene has no truth.
    """
    if not config.estimates:
        raise DataError("hgloc score needs at least one estimates file")
    truths, by_name = _truths(config)
    rows = []
    for est in map(Path, config.estimates):
        scene = _match_scene(est, truths) if by_name else next(iter(truths))
        if scene is None:
            raise DataError(
                f"{est}: no ground truth for scene {est.stem.split('_', 1)[0]!r} in "
                f"{config.truth} (have: {', '.join(sorted(truths))}; name the file "
                "<scene>_<method>.txt)"
            )
        numbers = score_frames(
            read_estimates(est, config.convention), truths[scene],
            threshold=config.threshold, units_cm=config.units_cm,
        )  # fmt: skip
        rows.append({"method": _method_of(est, scene), "scene": scene, "file": str(est), **numbers})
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
    """Return the markdown table ``hgloc score`` prints (rows and per-method averages)."""
    keys = [f"{cm:g}cm_{deg:g}deg" for cm, deg in RECALL_THRESHOLDS]
    thr = rows[0]["threshold"] if rows else 5.0
    head = ["method", "scene", "frames", "scored", "missing", "extra", "median cm", "median deg"]
    head += [k.replace("cm_", " cm / ").replace("deg", " deg") for k in keys]
    head += [f"pose error <= {thr:g}"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in [*rows, *_average(rows)]:
        cells = [r["method"], r["scene"], str(r["frames"]), str(r["scored"]), str(r["missing"]),
                 str(r["extra"]), f"{r['median_translation_cm']:.1f}",
                 f"{r['median_rotation_deg']:.2f}"]  # fmt: skip
        cells += [f"{100 * r['recall'][k]:.1f}%" for k in keys]
        cells += [f"{100 * r['pose_error_recall']:.1f}%"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _is_our_json(path: Path) -> bool:
    try:
        return json.loads(path.read_text()).get("written_by") == "hgloc score"
    except (OSError, ValueError, AttributeError):
        return False


def run_score(config: ScoreConfig) -> list[dict]:
    """``hgloc score``: print the table, write ``--json`` and ``--plot``; return the rows."""
    rows = score(config)
    print(score_table(rows), end="")
    for r in rows:
        if r["missing"]:
            shown = ", ".join(r["missing_names"][:5]) + (" ..." if r["missing"] > 5 else "")
            print(f"{r['method']} ({r['scene']}): {r['missing']} frame(s) without an estimate "
                  f"(counted as failures): {shown}")  # fmt: skip
        if r["extra"]:
            print(f"{r['method']} ({r['scene']}): {r['extra']} estimate(s) of frames the truth "
                  "does not hold (not scored)")  # fmt: skip
    if config.plot:
        curves = {f"{r['method']} ({r['scene']})": r["pose_errors"] for r in rows}
        recall_curves_plot(Path(config.plot), curves, xlabel="pose error: max(cm, deg)")
    if config.json:
        report = {"written_by": "hgloc score",
                  "rows": [{k: v for k, v in r.items() if k != "pose_errors"} for r in rows],
                  "average": _average(rows)}  # fmt: skip
        text = json.dumps(report, indent=2) + "\n"
        atomic_write(Path(config.json), lambda p: p.write_text(text), is_ours=_is_our_json,
                     what="a score report written by hgloc score")  # fmt: skip
    return rows
