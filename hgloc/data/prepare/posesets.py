"""Pose sets: several ground truths of one 7-Scenes scene beside the same image shards.

``hgloc prepare --pose-source original,sfm --pgt DIR`` stores the images once and, per
frame, one pose per source: ``original`` (the dataset's ``pose.txt``) and the pseudo ground
truths read by :mod:`hgloc.data.readers.pgt`. The first source's pose is the shards' ``q``/``t``
(what readers of one pose set see); every source is also ``poses/<source>/q``, ``t``, ``f``
(schema: :mod:`hgloc.data.prepare.schema`), and the manifest lists them as ``pose_sources``.

Every frame of a split must have a line in each pGT file of that split, and every line must
name a frame of the split: a missing or an extra frame is a :class:`~hgloc.core.errors.DataError`
naming the pGT file and the scene, or, with ``--on-error skip``, a ``skipped`` entry (a
frame without a pose is left out of the shards, so every pose set covers the same frames).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hgloc.core.errors import DataError
from hgloc.data.readers.base import SPLITS, FrameRecord, Listing, Problems, SceneSource
from hgloc.data.readers.formats import formats, get_format
from hgloc.data.readers.pgt import (
    PGT_SOURCES,
    POSE_SOURCES,
    PgtPose,
    find_pgt_file,
    pgt_frame_name,
    read_pgt,
)

__all__ = ["PoseSets", "check_pose_sources"]


def check_pose_sources(sources, pgt: Path | None, fmt: str) -> tuple[str, ...] | None:
    """Return the pose sets asked for, or None for the dataset's own poses alone (the default).

    Args:
        sources: ``--pose-source``: names of :data:`~hgloc.data.readers.pgt.POSE_SOURCES`,
            the shards' ``q``/``t`` first; None: ``original`` alone.
        pgt: the ``--pgt`` folder of the pGT files; None without pGT sources.
        fmt: the ``--format`` of the dataset (only 7-Scenes has pGT files).

    Raises:
        ValueError: an unknown or repeated source, ``--pgt`` without a pGT source or the
            reverse, either outside 7-Scenes, or a ``--pgt`` that is not a folder.
    """
    if sources is None and pgt is None:
        return None
    sources = list(sources or ["original"])
    unknown = [s for s in sources if s not in POSE_SOURCES]
    if unknown or not sources:
        raise ValueError(
            f"unknown --pose-source {', '.join(unknown) or '(none)'}: expected one or more of "
            f"{', '.join(POSE_SOURCES)}"
        )
    if len(set(sources)) != len(sources):
        raise ValueError(f"--pose-source names a source twice: {','.join(sources)}")
    if not get_format(fmt).pgt:
        covered = " and ".join(f.title for f in formats() if f.pgt)
        raise ValueError(
            f"--pose-source and --pgt are for {covered} only (the pGT files cover its scenes); "
            f"this is --format {fmt}"
        )
    wanted = [s for s in sources if s in PGT_SOURCES]
    if wanted and pgt is None:
        raise ValueError(f"--pose-source {','.join(wanted)} needs --pgt DIR (the pGT files)")
    if pgt is not None and not wanted:
        raise ValueError("--pgt is read only with --pose-source dslam and/or sfm")
    if pgt is not None and not Path(pgt).is_dir():
        raise ValueError(f"--pgt {pgt}: not a folder")
    return None if sources == ["original"] else tuple(sources)


class PoseSets:
    """The pose sets of one scene: its pGT files, read and checked before any work."""

    def __init__(self, sources: tuple[str, ...], pgt: Path | None, src: SceneSource):
        """Read every pGT file of the scene (each split of each pGT source).

        Args:
            sources: the sources, the shards' ``q``/``t`` first (:func:`check_pose_sources`).
            pgt: the ``--pgt`` folder (None when every source is ``original``).
            src: the scene.

        Raises:
            DataError: a pGT file that is missing or does not read (:func:`read_pgt`),
                whatever ``--on-error``.
        """
        self.sources, self.scene = tuple(sources), src.name
        single = sum(s in PGT_SOURCES for s in sources) == 1
        self.files: dict[tuple[str, str], Path] = {}
        self.tables: dict[tuple[str, str], dict[tuple[int, int], PgtPose]] = {}
        for source in (s for s in sources if s in PGT_SOURCES):
            for split in SPLITS:
                path = find_pgt_file(pgt, source, src.name, split, single)
                self.files[source, split] = path
                self.tables[source, split] = read_pgt(path)

    def check(self, listing: Listing, split: str, problems: Problems, src: SceneSource) -> Listing:
        """Return ``listing`` without the frames some pGT file has no pose for.

        Missing and extra frames go to ``problems`` (raised under ``fail``).

        Args:
            listing: the frames the scene's reader listed for ``split``.
            split: ``train`` or ``test``.
            problems: where each missing or extra frame is reported (``--on-error``).
            src: the scene, for the messages.

        Raises:
            DataError: under ``--on-error fail``, the first missing or extra frame.
        """
        records = listing.records
        keys = {(r.seq, r.frame) for r in records}
        listed = {r.seq for r in records}
        # A sequence named by the split file that did not list is reported already.
        unlisted = set(listing.sequences) - listed
        dropped: set[tuple[int, int]] = set()
        for (source, sp), table in self.tables.items():
            if sp != split:
                continue
            path = self.files[source, split]
            for r in records:
                if (r.seq, r.frame) not in table:
                    dropped.add((r.seq, r.frame))
                    err = DataError(
                        f"scene {self.scene!r}: {path}: no {source} pose for "
                        f"{pgt_frame_name(r.seq, r.frame)}, a frame of the {split} split "
                        f"({src.describe(r, 'color')})"
                    )
                    problems.report(err, split, r.seq, r.frame, str(path))
            for (seq, frame), row in sorted(table.items()):
                if (seq, frame) in keys or seq in unlisted:
                    continue
                err = DataError(
                    f"scene {self.scene!r}: {path}:{row.line}: {row.name} is not a frame of "
                    f"the {split} split of {src.path}"
                )
                problems.report(err, split, seq, frame, f"{path}:{row.line}")
        kept = [r for r in records if (r.seq, r.frame) not in dropped]
        return Listing(kept, listing.sequences)

    def attach(self, res: dict, split: str) -> dict:
        """Return a decoded frame with every pose set, its ``q``/``t`` the first source's.

        ``pose_sets`` is ``{source: (q, t, f)}`` float32 (``f`` the RGB focal length in
        pixels, NaN for ``original``); ``res`` itself is not modified.

        Args:
            res: a decoded frame of :class:`~hgloc.data.prepare.workers.Runner` (``rec``,
                ``q``, ``t``, ...), one :meth:`check` kept.
            split: the frame's split, ``train`` or ``test``.
        """
        rec: FrameRecord = res["rec"]
        sets = {}
        for source in self.sources:
            if source == "original":
                sets[source] = (res["q"], res["t"], np.float32(math.nan))
            else:
                row = self.tables[source, split][rec.seq, rec.frame]
                sets[source] = (
                    np.asarray(row.q, np.float32),
                    np.asarray(row.t, np.float32),
                    np.float32(row.f),
                )
        q, t, _ = sets[self.sources[0]]
        return {**res, "q": q, "t": t, "pose_sets": sets}

    def fingerprint_row(self, rec: FrameRecord) -> list:
        """Return what a frame's shard content takes from the pGT files (for the fingerprint).

        Args:
            rec: the frame.

        Returns:
            ``[source, qw, qx, qy, qz, tx, ty, tz, f]`` per pGT source (none for
            ``original``).
        """
        row = []
        for source in self.sources:
            if source != "original":
                p = self.tables[source, rec.split][rec.seq, rec.frame]
                row.append([source, *p.q, *p.t, p.f])
        return row

    def describe(self) -> dict:
        """Return the manifest's ``source.pgt``: ``{source: {split: path}}``."""
        out: dict[str, dict[str, str]] = {}
        for (source, split), path in self.files.items():
            out.setdefault(source, {})[split] = str(path.resolve())
        return out
