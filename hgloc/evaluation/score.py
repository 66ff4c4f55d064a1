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
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from hgloc.atomic import atomic_write
from hgloc.data.readers.posefile import CONVENTIONS, read_poses
from hgloc.errors import DataError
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
    are read (the ninth is the focal length of the ground-truth files). ``convention`` is what a text file holds; JSON lines are always
    camera-to-world (what ``hgloc localize`` writes).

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
    columns = _columns(path)
    if columns is None or columns <= 8:
        return read_poses(path, convention)
    # The benchmark's ground-truth lists carry the focal length as a ninth column, and some
    # published estimates (DSAC*) two more values; its evaluator reads the first eight. The
    # copy of those eight lives in a private temporary folder, never beside the input.
    lines = path.read_text(encoding="utf-8-sig").splitlines()
    kept = [" ".join(line.split()[:8]) if len(line.split()) > 8 else line for line in lines]
    with tempfile.TemporaryDirectory(prefix="hgloc-score-") as folder:
        tmp = Path(folder) / path.name
        tmp.write_text("\n".join(kept) + "\n")
        try:
            return read_poses(tmp, convention, "txt")
        except DataError as err:
            raise DataError(str(err).replace(str(tmp), str(path))) from None


def _columns(path: Path) -> int | None:
    for line in path.read_text(encoding="utf-8-sig", errors="replace").splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            return len(line.split())
    return None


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
        "'_'), or a folder of such files (each estimate <scene>_<method>.txt is scored "
        "against its scene's file)"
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
    threshold: float = option(5.0, help="pose-error recall threshold: N cm and N degrees")
    units_cm: float = option(100.0, help="centimetres per unit of the poses (metres: 100)")
    plot: str | None = option(None, help="write the cumulative pose-error curves to this PNG")
    json: str | None = option(None, help="write every number printed to this JSON file")


def _scene_of(path: Path) -> str:
    return path.stem.split("_", 1)[0]


def _method_of(path: Path, scene: str) -> str:
    stem = path.stem
    return (
        stem[len(scene) + 1 :]
        if stem.startswith(f"{scene}_") and len(stem) > len(scene) + 1
        else stem
    )


def _truths(config: ScoreConfig) -> dict[str, dict]:
    root = Path(config.truth)
    if root.is_dir():
        files = sorted(root.glob("*_test.txt"))
        if not files:
            raise DataError(f"{root}: no <scene>_test.txt ground-truth file in this folder")
    elif root.is_file():
        files = [root]
    else:
        raise DataError(f"{root}: ground truth not found (a pose file or a folder of them)")
    return {_scene_of(f): read_estimates(f, config.truth_convention) for f in files}


def score(config: ScoreConfig) -> list[dict]:
    """Score every estimate file of ``config``; return one row per (method, scene).

    Raises:
        DataError: a file that cannot be read, or an estimate whose scene has no truth.
    """
    if not config.estimates:
        raise DataError("hgloc score needs at least one estimates file")
    truths = _truths(config)
    rows = []
    for est in map(Path, config.estimates):
        scene = next(iter(truths)) if Path(config.truth).is_file() else _scene_of(est)
        if scene not in truths:
            raise DataError(
                f"{est}: no ground truth for scene {scene!r} in {config.truth} "
                f"(have: {', '.join(sorted(truths))})"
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
