"""Pose files: write and strictly read the text formats other localization tools exchange.

Formats (``format=``):

- ``"txt"``: one line per image, ``name qw qx qy qz tx ty tz``, whitespace separated. With
  ``convention="cam_to_world"`` this is the plain pose list (hgloc's own convention:
  ``q`` rotates camera axes into the world, ``t`` is the camera centre); with
  ``convention="world_to_cam"`` it is the COLMAP-style file that hloc and the
  visuallocalization.net benchmark take (``q`` the conjugate rotation, ``t = -R^T c``).
- ``"csv"``: a header ``image,qw,qx,qy,qz,tx,ty,tz`` then one row per image.
- ``"jsonl"``: one ``{"image": ..., "q": [...], "t": [...]}`` object per line (what
  ``hgloc localize`` prints by default).

:data:`NAMED_FORMATS` maps the ``hgloc localize --format`` names (``jsonl``, ``csv``,
``poses``, ``colmap``) to ``(format, convention)``.

Quaternions are ``(w, x, y, z)``. Readers accept blank lines, ``#`` comment lines, CRLF
line ends and a UTF-8 BOM, and reject anything else with a :class:`~hgloc.core.errors.DataError`
naming the file and line: a wrong column count, a value that is not a finite number, a
quaternion whose norm is off 1 by more than :data:`UNIT_TOLERANCE`, a duplicate name.
Values are written to 10 decimals (a round trip is exact to ~1e-10). A ``txt`` file written
camera-to-world (and a ``csv`` one world-to-camera) starts with a :data:`HEADERS` comment
stating its convention, so that a reader knows it (``hgloc score``); a world-to-camera ``txt``
file stays the benchmark's plain lines. Files are read once, streamed and bounded
(:func:`scan_poses`): a pipe works, a named FIFO or a device is refused, and so are files over
256 MiB and lines over 64 Ki characters.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import json
import math
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path

import torch

from hgloc.core.atomic import atomic_write
from hgloc.core.errors import DataError
from hgloc.data.readers.fields import parse_numbers, text_lines
from hgloc.geometry import canonical_quaternion, invert_pose

__all__ = [
    "CONVENTIONS",
    "CSV_HEADER",
    "FORMATS",
    "HEADERS",
    "NAMED_FORMATS",
    "UNIT_TOLERANCE",
    "PoseRows",
    "header_convention",
    "name_problem",
    "read_pose_table",
    "read_poses",
    "scan_poses",
    "write_poses",
]

CONVENTIONS = ("cam_to_world", "world_to_cam")
FORMATS = ("txt", "csv", "jsonl")
#: ``hgloc localize --format`` names -> ``(format, convention)``.
NAMED_FORMATS = {
    "jsonl": ("jsonl", "cam_to_world"),
    "csv": ("csv", "cam_to_world"),
    "poses": ("txt", "cam_to_world"),
    "colmap": ("txt", "world_to_cam"),
}
CSV_HEADER = ("image", "qw", "qx", "qy", "qz", "tx", "ty", "tz")
#: The comment line that starts the files hgloc writes in its own conventions, so that a
#: reader (``hgloc score``) knows what they hold: every ``txt`` file camera-to-world
#: (``predictions.txt``, ``localize --format poses``) and a ``csv`` file world-to-camera. A
#: world-to-camera ``txt`` file (``estimates.txt``, ``--format colmap|visloc``) stays the
#: benchmark's plain lines, and a ``csv`` file without it is camera-to-world.
HEADERS = {
    "cam_to_world": "# hgloc pose list, camera-to-world (q: camera axes to world axes, "
    "t: camera centre): name qw qx qy qz tx ty tz",
    "world_to_cam": "# hgloc pose list, world-to-camera (q: world axes to camera axes, "
    "t = -R^T c): name qw qx qy qz tx ty tz",
}
#: Largest accepted ``| ||q|| - 1 |`` of a quaternion read or written.
UNIT_TOLERANCE = 1e-3
_DECIMALS = 10


def _check_choice(value: str, choices, what: str) -> None:
    if value not in choices:
        raise ValueError(f"unknown {what} {value!r}: expected one of {', '.join(choices)}")


def name_problem(name: str, format: str = "txt") -> str | None:
    """Return why ``name`` cannot be written as an image name in ``format``, or None.

    ``txt`` names must be non-empty and hold no whitespace; ``csv`` names no line breaks
    and no surrounding whitespace; in both a leading ``#`` would read back as a comment.

    Args:
        name: the image name to write.
        format: ``txt``, ``csv`` or ``jsonl`` (which holds any name).

    Returns:
        None when the name can be written, else why not, for a message.

    Raises:
        ValueError: an unknown ``format``.
    """
    _check_choice(format, FORMATS, "pose file format")
    if format == "jsonl":
        return None
    if not name:
        return "an empty name"
    if format == "txt" and any(c.isspace() for c in name):
        return f"{name!r} contains whitespace, which the pose list format cannot hold"
    if format == "csv" and ("\n" in name or "\r" in name or name != name.strip()):
        return f"{name!r} has a line break or surrounding whitespace"
    if name.startswith("#"):
        return f"{name!r} starts with '#', which reads back as a comment"
    return None


def _fmt(v: float) -> str:
    v = round(float(v), _DECIMALS)
    return repr(v + 0.0)  # + 0.0 turns -0.0 into 0.0


def _record_pose(rec: Mapping, index: int, convention: str) -> tuple[str, list, list]:
    if "error" in rec or "q" not in rec or "t" not in rec:
        raise ValueError(
            f"record {index} ({rec.get('image')!r}) has no pose: {rec.get('error', 'no q/t')}"
        )
    name = str(rec["image"])
    q = torch.as_tensor([float(v) for v in rec["q"]], dtype=torch.float64)
    t = torch.as_tensor([float(v) for v in rec["t"]], dtype=torch.float64)
    if q.shape != (4,) or t.shape != (3,):
        raise ValueError(f"record {index} ({name!r}): q must have 4 values and t 3")
    if not bool(torch.isfinite(q).all() and torch.isfinite(t).all()):
        raise ValueError(f"record {index} ({name!r}): pose is not finite")
    norm = float(q.norm())
    if abs(norm - 1) > UNIT_TOLERANCE:
        raise ValueError(f"record {index} ({name!r}): quaternion norm {norm:.6g} is not 1")
    if convention == "world_to_cam":
        q, t = invert_pose(q, t)  # normalises; q canonical
    elif q[0] < 0:
        q = -q
    return name, q.tolist(), t.tolist()


def _header(convention: str, format: str) -> str | None:
    if (format, convention) in (("txt", "cam_to_world"), ("csv", "world_to_cam")):
        return HEADERS[convention]
    return None


def _lines(records: Iterable[Mapping], convention: str, format: str) -> Iterator[str]:
    header = _header(convention, format)
    if header is not None:
        yield header + "\n"
    if format == "csv":
        yield ",".join(CSV_HEADER) + "\n"
    seen: set[str] = set()
    for i, rec in enumerate(records):
        name, q, t = _record_pose(rec, i, convention)
        problem = name_problem(name, format)
        if problem is not None:
            raise ValueError(f"record {i}: cannot write image name {problem}")
        if format != "jsonl":
            if name in seen:
                raise ValueError(f"record {i}: duplicate image name {name!r}")
            seen.add(name)
        if format == "jsonl":
            if convention == "world_to_cam":
                q, t = [float(_fmt(v)) for v in q], [float(_fmt(v)) for v in t]
            yield json.dumps({"image": name, "q": q, "t": t}) + "\n"
        elif format == "csv":
            buf = io.StringIO()
            csv.writer(buf, lineterminator="\n").writerow([name, *map(_fmt, q + t)])
            yield buf.getvalue()
        else:
            yield " ".join([name, *map(_fmt, q + t)]) + "\n"


def write_poses(
    path_or_file, records: Iterable[Mapping], convention: str = "cam_to_world", format: str = "txt"
) -> int:
    """Write pose records and return how many poses were written.

    Args:
        path_or_file: a path (written atomically: the complete file or nothing, via
            :func:`hgloc.core.atomic.atomic_write`) or an open text file (written and flushed a
            record at a time, e.g. ``sys.stdout``).
        records: mappings ``{"image", "q", "t"}`` with camera-to-world poses, as
            :func:`hgloc.deploy.localize.localize` yields (``q`` wxyz, unit within
            :data:`UNIT_TOLERANCE`). For arrays use
            ``[{"image": n, "q": q, "t": t} for n, q, t in zip(names, qs, ts)]``.
        convention: ``cam_to_world`` (written as given, sign made ``w >= 0``) or
            ``world_to_cam`` (each pose inverted first).
        format: ``txt``, ``csv`` or ``jsonl`` (see the module docstring).

    Raises:
        ValueError: a record without a pose (an ``error`` record), a non-unit or non-finite
            pose, a name the format cannot hold (see :func:`name_problem`), or a duplicate
            name (``txt``, ``csv``). Nothing is left at ``path`` then.
    """
    _check_choice(convention, CONVENTIONS, "pose convention")
    _check_choice(format, FORMATS, "pose file format")
    header = (format == "csv") + (_header(convention, format) is not None)

    def write(f, flush: bool) -> int:
        n = 0
        for line in _lines(records, convention, format):
            f.write(line)
            n += 1
            if flush:
                f.flush()
        return n - header

    if hasattr(path_or_file, "write"):
        return write(path_or_file, flush=True)
    count: list[int] = []

    def write_path(tmp: Path) -> None:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            count.append(write(f, flush=False))

    atomic_write(path_or_file, write_path)
    return count[0]


def header_convention(line: str) -> str | None:
    """Return the convention a comment line declares (:data:`HEADERS`), or None.

    ``# hgloc pose list, camera-to-world ...`` gives ``cam_to_world``, ``# hgloc pose list,
    world-to-camera ...`` ``world_to_cam``; any other line None.

    Args:
        line: a line of a pose file (surrounding whitespace is ignored).
    """
    for convention, header in HEADERS.items():
        if line.strip().startswith(header.split(" (", 1)[0]):
            return convention
    return None


@dataclasses.dataclass(frozen=True)
class PoseRows:
    """The poses of a pose file as written, before any convention is applied.

    Attributes:
        path: the file.
        names: image names in file order.
        values: ``(N, 7)`` float64 ``qw qx qy qz tx ty tz`` as written (``q`` unit within
            :data:`UNIT_TOLERANCE`).
        lines: ``lines[i]`` is the line number (from 1) of ``names[i]``.
        format: ``txt``, ``csv`` or ``jsonl``.
        declared: the convention the file states in its :data:`HEADERS` comment, or None.
        digest: SHA-256 (hex) of the text read (line ends as LF, BOM dropped): equal for
            copies of one file.
    """

    path: Path
    names: list[str]
    values: torch.Tensor
    lines: list[int]
    format: str
    declared: str | None
    digest: str = ""

    def camera_to_world(self, convention: str) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(q (N, 4), t (N, 3))`` camera-to-world of rows that hold ``convention``.

        ``q`` is wxyz with ``w >= 0``, ``t`` the camera centre; float64.

        Args:
            convention: what the rows hold, ``cam_to_world`` (returned as written, the sign
                of ``q`` made ``w >= 0``) or ``world_to_cam`` (each pose inverted).

        Raises:
            ValueError: an unknown ``convention``.
        """
        _check_choice(convention, CONVENTIONS, "pose convention")
        q, t = canonical_quaternion(self.values[:, :4]), self.values[:, 4:].clone()
        if convention == "world_to_cam" and len(self.names):
            q, t = invert_pose(q, t)
        return q, t


def _parse_jsonl(where: str, line: str) -> tuple[str, list[float]]:
    try:
        rec = json.loads(line)
    except json.JSONDecodeError as err:
        raise DataError(f"{where}: not a JSON object: {err.msg}") from None
    except RecursionError:
        raise DataError(f"{where}: not a pose record (JSON nested too deeply)") from None
    if not isinstance(rec, dict):
        raise DataError(f"{where}: not a JSON object")
    if "error" in rec:
        raise DataError(f"{where}: an error record ({rec['error']}), not a pose")
    name, q, t = rec.get("image"), rec.get("q"), rec.get("t")
    if not isinstance(name, str) or not isinstance(q, list) or not isinstance(t, list):
        raise DataError(f"{where}: expected keys image (a string), q and t (lists)")
    if len(q) != 4 or len(t) != 3:
        raise DataError(f"{where}: q must have 4 values and t 3, got {len(q)} and {len(t)}")
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in q + t):
        raise DataError(f"{where}: q and t must hold numbers")
    return name, parse_numbers([repr(float(v)) for v in q + t], where, CSV_HEADER[1:])


def _detect(line: str) -> str:
    if line.startswith("{"):
        return "jsonl"
    return "csv" if line.replace(" ", "") == ",".join(CSV_HEADER) else "txt"


def _parse_row(where: str, line: str, format: str, extra_columns: bool):
    if format == "jsonl":
        return _parse_jsonl(where, line)
    fields = next(csv.reader([line])) if format == "csv" else line.split()
    if format == "csv":
        fields = [f.strip() for f in fields]
    if len(fields) != 8 and not (extra_columns and len(fields) > 8):
        wanted = "at least 8" if extra_columns else "8"
        raise DataError(
            f"{where}: expected {wanted} columns (name qw qx qy qz tx ty tz), got {len(fields)}"
        )
    return fields[0], parse_numbers(fields[1:8], where, CSV_HEADER[1:])


def scan_poses(path, format: str = "auto", *, extra_columns: bool = False) -> PoseRows:
    """Return the rows of a pose file as written, reading it once (a pipe works).

    The file is streamed by :func:`hgloc.data.readers.fields.text_lines` (bounded: at most
    :data:`~hgloc.data.readers.fields.MAX_TEXT_BYTES` bytes and lines of at most
    :data:`~hgloc.data.readers.fields.MAX_LINE_CHARS` characters; named FIFOs and devices
    refused). Arguments and checks are :func:`read_pose_table`'s; a :data:`HEADERS` comment
    before the first row sets ``declared``.

    Args:
        path: the file.
        format: ``txt``, ``csv``, ``jsonl``, or ``auto`` (told by the first content line; an
            empty file reads as ``txt``).
        extra_columns: accept ``txt`` and ``csv`` rows of more than 8 columns and read their
            first 8.

    Raises:
        DataError: ``path:line: what is wrong`` (see the module docstring), or an unreadable
            file.
        ValueError: an unknown ``format``.
    """
    _check_choice(format, ("auto", *FORMATS), "pose file format")
    path = Path(path)
    names: list[str] = []
    values: list[list[float]] = []
    first_line: dict[str, int] = {}
    declared, csv_header_seen = None, False
    digest = hashlib.sha256()
    for n, line in text_lines(path, "pose file"):
        digest.update(line.encode() + b"\n")
        line, where = line.strip(), f"{path}:{n}"
        if not line or line.startswith("#"):
            declared = declared or (header_convention(line) if not names else None)
            continue
        format = _detect(line) if format == "auto" else format
        if format == "csv" and not csv_header_seen:
            if line.replace(" ", "") != ",".join(CSV_HEADER):
                raise DataError(f"{where}: expected the CSV header {','.join(CSV_HEADER)}")
            csv_header_seen = True
            continue
        name, vals = _parse_row(where, line, format, extra_columns)
        norm = math.sqrt(sum(v * v for v in vals[:4]))
        if abs(norm - 1) > UNIT_TOLERANCE:
            raise DataError(
                f"{where}: quaternion norm is {norm:.6g}, not 1 (tolerance {UNIT_TOLERANCE:g})"
            )
        if name in first_line:
            raise DataError(f"{where}: duplicate name {name!r} (first on line {first_line[name]})")
        first_line[name] = n
        names.append(name)
        values.append(vals)
    v = torch.tensor(values, dtype=torch.float64).reshape(-1, 7)
    fmt = "txt" if format == "auto" else format
    return PoseRows(path, names, v, list(first_line.values()), fmt, declared, digest.hexdigest())


def read_poses(
    path, convention: str = "cam_to_world", format: str = "auto", *, extra_columns: bool = False
) -> tuple[list[str], torch.Tensor, torch.Tensor]:
    """Return ``(names, q (N, 4), t (N, 3))`` of a pose file, always camera-to-world.

    :func:`read_pose_table` without the line numbers; the arguments, checks and errors are
    the same.

    Args:
        path: the file (read once, streamed and bounded: see :func:`scan_poses`).
        convention: what the file holds, ``cam_to_world`` or ``world_to_cam`` (inverted on
            reading).
        format: ``txt``, ``csv``, ``jsonl``, or ``auto`` (told by the first content line).
        extra_columns: accept ``txt`` and ``csv`` rows of more than 8 columns and read their
            first 8.
    """
    names, q, t, _ = read_pose_table(path, convention, format, extra_columns=extra_columns)
    return names, q, t


def read_pose_table(
    path, convention: str = "cam_to_world", format: str = "auto", *, extra_columns: bool = False
) -> tuple[list[str], torch.Tensor, torch.Tensor, list[int]]:
    """Return ``(names, q (N, 4), t (N, 3), lines)`` of a pose file, always camera-to-world.

    ``lines[i]`` is the line number (from 1) of ``names[i]``, for messages about the rows.

    Args:
        path: the file (read once, streamed and bounded: see :func:`scan_poses`).
        convention: what the file holds: ``cam_to_world`` or ``world_to_cam`` (a COLMAP /
            hloc / visuallocalization.net file); the latter is inverted on reading. A file
            whose :data:`HEADERS` comment states the other convention is an error.
        format: ``txt``, ``csv``, ``jsonl``, or ``auto``: ``jsonl`` when the first content
            line starts with ``{``, ``csv`` when it is the CSV header, else ``txt``.
        extra_columns: accept ``txt`` and ``csv`` rows of more than 8 columns and read their
            first 8 (the visual-localization benchmark's lists carry the focal length as a
            ninth, some published estimates more values; its evaluator reads the first
            eight). False (the default): a row of other than 8 columns is an error.

    Returns:
        Names in file order, float64 unit quaternions wxyz with ``w >= 0`` and translations
        (camera centres in the world).

    Raises:
        DataError: ``path:line: what is wrong`` (see the module docstring), an unreadable
            file, or a header that states another convention than ``convention``.
    """
    _check_choice(convention, CONVENTIONS, "pose convention")
    rows = scan_poses(path, format, extra_columns=extra_columns)
    if rows.declared is not None and rows.declared != convention:
        raise DataError(
            f"{rows.path}: its header says the poses are {rows.declared}, not {convention}"
        )
    q, t = rows.camera_to_world(convention)
    return rows.names, q, t, rows.lines
