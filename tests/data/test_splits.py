"""hgloc.data.splits: --val hold-out rules."""

from __future__ import annotations

import numpy as np
import pytest

from hgloc.core.errors import HglocError
from hgloc.data.splits import TAIL_FRACTION, holdout


def test_holdout_rules():
    seq = np.repeat([1, 2, 3], 10)
    frame = np.tile(np.arange(10), 3)
    whole = holdout(seq, frame, "auto")
    assert set(seq[whole.val]) == {3} and set(seq[whole.train]) == {1, 2}
    assert "seq-03 (10 frames)" == whole.description
    two = holdout(seq[:20], frame[:20][::-1].copy(), "auto")  # frame numbers out of order
    k = int(np.ceil(TAIL_FRACTION * 10))
    for s in (1, 2):
        val_frames = sorted(frame[:20][::-1][two.val][seq[two.val] == s])
        assert val_frames == list(range(10 - k, 10))  # a contiguous tail, never interleaved
    assert not set(two.val) & set(two.train) and len(two.val) + len(two.train) == 20
    named = holdout(seq, frame, "seq-1,seq-02")
    assert set(seq[named.val]) == {1, 2}
    assert holdout(seq, frame, "none").val.size == 0
    with pytest.raises(HglocError, match="seq-07 not in the training split"):
        holdout(seq, frame, "seq-7")
    with pytest.raises(HglocError, match="every training frame"):
        holdout(seq, frame, "seq-1,seq-2,seq-3")
    with pytest.raises(ValueError, match="expected none, auto or seq-N") as err:
        holdout(seq, frame, "10%")
    assert not isinstance(err.value, HglocError)  # an argument error: exit code 2
