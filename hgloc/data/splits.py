"""Validation frames held out of a scene's training split (``hgloc train --val``).

Nothing in hgloc chooses on the test split: whatever must be chosen (a checkpoint, a beta)
is chosen on frames held out from the training split. :func:`holdout` turns a ``--val``
spec into two disjoint lists of indices into the training :class:`~hgloc.data.ShardDataset`:

- ``none``: no validation; every training frame is trained on.
- ``auto``: one whole training sequence (the highest-numbered) when the scene has at least
  three, else the last :data:`TAIL_FRACTION` of the frames of each training sequence as one
  contiguous block (by frame number). Never interleaved frames: neighbouring frames of a
  video are nearly the same image, so they would leak.
- ``seq-N[,seq-M]``: exactly those training sequences.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from hgloc.core.errors import HglocError

__all__ = ["Holdout", "TAIL_FRACTION", "VAL_CHOICES", "holdout", "parse_val"]

#: Share of each training sequence held out by ``--val auto`` in scenes with fewer than three.
TAIL_FRACTION = 0.15
#: The fixed ``--val`` values (besides ``seq-N[,seq-M]``).
VAL_CHOICES = ("none", "auto")
_SEQ = re.compile(r"^seq-?0*(\d+)$")


@dataclass(frozen=True)
class Holdout:
    """Indices into the training split: the frames trained on and the held-out ones."""

    train: np.ndarray
    val: np.ndarray
    description: str  # e.g. "seq-02 (1000 frames)"; "" without validation

    @property
    def enabled(self) -> bool:
        """Whether any frame is held out (False for ``--val none``)."""
        return self.val.size > 0


def parse_val(spec: str) -> str | tuple[int, ...]:
    """Return ``"none"``, ``"auto"`` or the sequence numbers of a ``--val`` value.

    Args:
        spec: the ``--val`` value: ``none``, ``auto`` or ``seq-N[,seq-M]`` (case and
            surrounding spaces ignored; ``seq2``, ``seq-02`` and ``seq-2`` are the same).

    Returns:
        ``"none"``, ``"auto"``, or a tuple of the sequence numbers, duplicates dropped, in
        the order given.

    Raises:
        ValueError: anything else, with the accepted forms (an argument error: exit code 2).
    """
    text = str(spec).strip().lower()
    if text in VAL_CHOICES:
        return text
    seqs = []
    for part in text.split(","):
        m = _SEQ.match(part.strip())
        if not m:
            raise ValueError(f"--val {spec!r}: expected none, auto or seq-N[,seq-M] (e.g. seq-02)")
        seqs.append(int(m.group(1)))
    return tuple(dict.fromkeys(seqs))


def _seq_names(seqs) -> str:
    return ",".join(f"seq-{s:02d}" for s in seqs)


def holdout(seq: np.ndarray, frame: np.ndarray, spec: str, where: str = "scene") -> Holdout:
    """Split training frames (their sequence and frame numbers) by a ``--val`` spec.

    Args:
        seq: ``(N,)`` integer sequence numbers of the training split's frames.
        frame: ``(N,)`` integer frame numbers within their sequences.
        spec: ``none``, ``auto`` or ``seq-N[,seq-M]``.
        where: names the scene in error messages.

    Returns:
        A :class:`Holdout` whose ``train`` and ``val`` are disjoint, sorted and cover
        every frame.

    Raises:
        ValueError: an unknown spec (:func:`parse_val`).
        HglocError: a sequence that is not in the training split, or a
            split that would leave nothing to train on.
    """
    seq, frame = np.asarray(seq, np.int64), np.asarray(frame, np.int64)
    every = np.arange(seq.size)
    parsed = parse_val(spec)
    present = sorted(set(seq.tolist()))
    if parsed == "none":
        return Holdout(every, every[:0], "")
    if parsed == "auto" and len(present) >= 3:
        parsed = (present[-1],)
    if parsed == "auto":
        val_mask = np.zeros(seq.size, bool)
        for s in present:
            idx = every[seq == s]
            idx = idx[np.argsort(frame[idx], kind="stable")]
            k = math.ceil(TAIL_FRACTION * idx.size) if idx.size > 1 else 0
            if k:
                val_mask[idx[-k:]] = True
        what = f"last {TAIL_FRACTION:.0%} of {_seq_names(present)}"
    else:
        missing = [s for s in parsed if s not in present]
        if missing:
            raise HglocError(
                f"--val {spec}: {_seq_names(missing)} not in the training split of {where} "
                f"(it has {_seq_names(present)})"
            )
        val_mask = np.isin(seq, parsed)
        what = _seq_names(parsed)
    val, train = every[val_mask], every[~val_mask]
    if train.size == 0:
        raise HglocError(f"--val {spec}: would hold out every training frame of {where}")
    if val.size == 0:
        raise HglocError(f"--val {spec}: holds out no frame of {where} (sequences too short)")
    return Holdout(train, val, f"{what} ({val.size} frames)")
