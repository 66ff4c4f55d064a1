"""``hgloc score``'s inputs: frame names, pose files and the scene each file is of.

The benchmark's frame names, each pose file read once in its own convention, and which scene
a file is:

- Names (:func:`normalise_name`) are matched as the visual-localization benchmark writes them,
  ``seq-03/frame-000844.color.png`` (12-Scenes ``data/frame-000178.color.jpg``); hgloc's own
  names (``seq-03/frame-000844``, or with a scene folder in front) name the same frame.
- Each input is read once (:func:`read_input`, through
  :func:`hgloc.data.readers.posefile.scan_poses`: streamed and bounded, so ``<(...)`` and
  pipes work; a named FIFO, a device such as ``/dev/zero``, a folder are refused), in the
  convention :func:`input_convention` finds: hgloc's header, else the format (CSV and JSON
  lines are ``hgloc localize``'s, camera-to-world), else ``--convention``, else the
  benchmark's names (world-to-camera), else a named refusal. Camera centres farther than
  :data:`~hgloc.data.readers.fields.MAX_POSITION_M` (10 km) are refused, naming the line.
- Scenes: a truth file ``<scene>_test.txt`` is of the scene before the last ``_``
  (:func:`truth_scene`); an estimate file ``<scene>_<method>.txt`` of the longest scene it
  starts with, else of a folder of its path (:func:`match_scene`); estimates whose names carry
  another known scene's folder (``heads/seq-03/...`` against chess) are refused
  (:func:`check_scene_names`).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import torch

from hgloc.core.errors import DataError
from hgloc.data.readers.fields import MAX_POSITION_M, check_position
from hgloc.data.readers.posefile import HEADERS, PoseRows, scan_poses
from hgloc.data.readers.twelvescenes.layout import ROOMS
from hgloc.paper import SEVEN_SCENES

__all__ = [
    "check_scene_names",
    "input_convention",
    "match_scene",
    "method_of",
    "normalise_name",
    "read_estimates",
    "read_input",
    "same_file",
    "same_scene",
    "truth_scene",
]

_FRAME_NAME = re.compile(r"(seq-\d+)/(frame-\d+)(?:\.color\.png)?$")
_TWELVE_NAME = re.compile(r"(?:^|/)data/(frame-\d+)(?:\.color\.jpg)?$")
#: A name exactly as the benchmark writes it (7-Scenes, 12-Scenes).
_BENCHMARK_NAME = re.compile(r"seq-\d+/frame-\d+(?:\.color\.png)?|data/frame-\d+(?:\.color\.jpg)?")
#: The scene folder in front of a frame name (``heads/seq-03/...``, ``apt1/kitchen/data/...``).
_SCENE_FOLDER = re.compile(r"(?:^|/)([^/]+)/(?:seq-\d+/frame-|([^/]+)/data/frame-)")
#: Scene names a frame name may carry in front: 7-Scenes' and 12-Scenes' (``apt1_kitchen``).
_KNOWN_SCENES = frozenset(SEVEN_SCENES) | {f"{a}_{r}" for a, rooms in ROOMS.items() for r in rooms}


def normalise_name(name: str) -> str:
    """Return the benchmark's name of a frame.

    The benchmark names 7-Scenes frames ``seq-XX/frame-XXXXXX.color.png`` and 12-Scenes
    frames ``data/frame-XXXXXX.color.jpg``.
    ``seq-03/frame-000844``, ``chess/seq-03/frame-000844.color.png`` and the benchmark's own
    name all give ``seq-03/frame-000844.color.png``; ``data/frame-000178``,
    ``apt1/kitchen/data/frame-000178.color.jpg`` and ``data/frame-000178.color.jpg`` give
    ``data/frame-000178.color.jpg``. A name of another shape is returned as it is (stripped
    of a leading ``./``).

    Args:
        name: a frame's name in a pose file (either path separator, ``/`` or Windows';
            surrounding whitespace ignored).
    """
    name = name.strip().replace("\\", "/")
    while name.startswith("./"):
        name = name[2:]
    m = _FRAME_NAME.search(name)
    if m:
        return f"{m.group(1)}/{m.group(2)}.color.png"
    m = _TWELVE_NAME.search(name)
    return f"data/{m.group(1)}.color.jpg" if m else name


def input_convention(rows: PoseRows, convention: str | None = None) -> str:
    """Return the convention of an input pose file: ``cam_to_world`` or ``world_to_cam``.

    In order: the one its hgloc header declares (:data:`~hgloc.data.readers.posefile.HEADERS`);
    ``cam_to_world`` for JSON lines and CSV (what ``hgloc localize`` writes); ``convention``
    when given (``--convention``); ``world_to_cam`` when every name is the benchmark's
    (``seq-03/frame-000844.color.png``, ``data/frame-000178.color.jpg``: its estimates and pGT
    files, ``hgloc eval``'s ``estimates.txt``).

    Args:
        rows: the file as :func:`hgloc.data.readers.posefile.scan_poses` read it.
        convention: ``--convention``: what a headerless text list holds, or None (not
            given).

    Raises:
        DataError: a headerless list of other names (or a headerless ``predictions.txt``,
            which an older ``hgloc eval`` wrote camera-to-world): its convention is not known.
    """
    if rows.declared is not None:
        return rows.declared
    if rows.format in ("jsonl", "csv"):
        return "cam_to_world"
    if convention is not None:
        return convention
    if rows.path.name != "predictions.txt" and all(map(_BENCHMARK_NAME.fullmatch, rows.names)):
        return "world_to_cam"
    why = (
        "a predictions.txt without hgloc's header (an older 'hgloc eval' wrote it camera-to-world)"
        if rows.path.name == "predictions.txt"
        else f"a pose list without hgloc's header ({HEADERS['cam_to_world'].split(' (')[0]}) "
        "whose names are not the benchmark's (seq-XX/frame-XXXXXX.color.png)"
    )
    raise DataError(
        f"{rows.path}: {why}, so whether it holds camera-to-world or world-to-camera poses is "
        "not known: pass --convention cam_to_world or --convention world_to_cam"
    )


def read_input(path, convention: str | None = None, *, units_cm: float = 100.0):
    """Return ``({benchmark name: (q wxyz, t)} camera-to-world, rows)`` of an input pose file.

    The file is read once (:func:`hgloc.data.readers.posefile.scan_poses`, any format it
    reads; columns after the eighth ignored, as the benchmark's reader does), in the
    convention :func:`input_convention` finds; ``rows`` is what was read.

    Args:
        path: the pose file (a pipe or ``<(...)`` too).
        convention: what a headerless text list holds, as :func:`input_convention`.
        units_cm: centimetres per unit of the poses (100 for metres), for the 10 km check.

    Raises:
        DataError: the reader's errors (``file:line: what``), an unknown convention, two
            names of one frame, or a camera centre beyond 10 km (``units_cm`` per unit).
    """
    rows = scan_poses(path, extra_columns=True)
    q, t = rows.camera_to_world(input_convention(rows, convention))
    metres = t * (units_cm / 100.0)
    far = torch.nonzero(metres.abs().amax(-1) > MAX_POSITION_M).flatten().tolist() if len(t) else []
    if far:  # the first such row, named by its line
        check_position(metres[far[0]].tolist(), f"{rows.path}:{rows.lines[far[0]]}")
    out: dict[str, tuple[list, list]] = {}
    for name, qi, ti in zip(rows.names, q.tolist(), t.tolist()):
        key = normalise_name(name)
        if key in out:
            raise DataError(f"{rows.path}: two poses for frame {key!r} (names differ only in form)")
        out[key] = (qi, ti)
    return out, rows


def read_estimates(path, convention: str | None = None) -> dict[str, tuple[list, list]]:
    """Return ``{benchmark name: (q wxyz, t)}`` camera-to-world of a pose file.

    :func:`read_input` without the rows: any format :func:`hgloc.data.readers.posefile.read_poses`
    reads (``hgloc localize``'s text, CSV and JSON lines, ``hgloc eval``'s ``predictions.txt``
    and ``estimates.txt``) and the benchmark's lists ``name qw qx qy qz tx ty tz [f ...]``.
    ``convention`` is what a headerless text file holds (:func:`input_convention`).

    Args:
        path: the pose file.
        convention: ``cam_to_world``, ``world_to_cam``, or None (found from the file).
    """
    return read_input(path, convention)[0]


def truth_scene(path: Path) -> str:
    """Return the scene of a truth file ``<scene>_test.txt``: its name before the last ``_``.

    ``apt1_kitchen_test.txt`` is of ``apt1_kitchen``.

    Args:
        path: the truth file.
    """
    return path.stem.rsplit("_", 1)[0]


def same_scene(a: str, b: str) -> bool:
    """Whether two scene names are one scene (``-`` and ``_`` alike).

    The benchmark names 12-Scenes rooms ``apt1_kitchen``, hgloc ``apt1-kitchen``.

    Args:
        a: one scene name.
        b: the other.
    """
    return a.replace("-", "_") == b.replace("-", "_")


def _named_for(stem: str, scene: str) -> bool:
    """Whether a file name ``stem`` is ``<scene>`` or ``<scene>_<method>``."""
    return same_scene(stem[: len(scene)], scene) and stem[len(scene) : len(scene) + 1] in ("", "_")


def match_scene(path: Path, scenes) -> str | None:
    """Return the scene of estimate file ``path`` among ``scenes``, or None.

    The longest scene its name starts with before a ``_`` (``<scene>_<method>.txt``), else
    the nearest folder of its path named as one (``runs/x/chess/eval/estimates.txt``); ``-``
    and ``_`` alike. None: no scene.

    Args:
        path: the estimate file.
        scenes: the scene names the truth holds.
    """
    for scene in sorted(scenes, key=len, reverse=True):
        if _named_for(path.stem, scene):
            return scene
    for part in reversed(path.parent.resolve().parts):
        for scene in scenes:
            if same_scene(part, scene):
                return scene
    return None


def method_of(path: Path, scene: str) -> str:
    """Return the method of estimate file ``path`` of ``scene``, its label in the table.

    ``<method>`` of ``<scene>_<method>.txt``, else the file's stem.

    Args:
        path: the estimate file.
        scene: its scene (:func:`match_scene`'s).
    """
    rest = path.stem[len(scene) + 1 :]
    return rest if rest and _named_for(path.stem, scene) else path.stem


def check_scene_names(est: Path, rows: PoseRows, scene: str) -> None:
    """Refuse estimates whose names carry a known scene folder other than ``scene``.

    Such names (``heads/seq-03/...`` against chess) would be scored as ``scene``'s frames.
    Only a known scene (7-Scenes', 12-Scenes') is checked.

    Args:
        est: the estimate file, for the message.
        rows: its rows as read.
        scene: the scene it is scored against.

    Raises:
        DataError: naming the other scene and one of its names.
    """
    if scene.replace("-", "_") not in _KNOWN_SCENES:
        return
    named = {}
    for name in rows.names:
        m = _SCENE_FOLDER.search(name.replace("\\", "/"))
        if m:
            folder = f"{m.group(1)}_{m.group(2)}" if m.group(2) else m.group(1)
            if folder.replace("-", "_") in _KNOWN_SCENES:
                named.setdefault(folder, name)
    other = {f: n for f, n in named.items() if not same_scene(f, scene)}
    if other:
        folder, name = next(iter(other.items()))
        raise DataError(
            f"{est}: names frames of scene {folder!r} ({name}), not of {scene!r}, the truth's "
            f"scene; score them against {folder}'s truth (scenes named: "
            f"{', '.join(sorted(named))})"
        )


def same_file(a: Path, b: Path) -> bool:
    """Whether two paths are one file (the same resolved path or inode); False if unreadable.

    Args:
        a: one path.
        b: the other.
    """
    try:
        return a.resolve() == b.resolve() or os.path.samefile(a, b)
    except OSError:
        return False
