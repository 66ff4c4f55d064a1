"""The reader interface: FrameRecord names, Problems (fail or skip), SceneSource's shared parts."""

from __future__ import annotations

import numpy as np
import pytest

from hgloc.core.errors import DataError
from hgloc.data.readers.base import SPLITS, FrameRecord, Listing, Problems, SceneSource


def rec(**kw) -> FrameRecord:
    base = dict(
        scene="s",
        split="train",
        seq=2,
        frame=7,
        color="a.png",
        depth=None,
        pose=None,
        stamp=("1:2", "-", "-"),
    )
    return FrameRecord(**{**base, **kw})


class Listed(SceneSource):
    """A scene whose frames and files are given: ``{split: [FrameRecord]}`` and bytes by name."""

    dataset, layout = "test", "memory"

    def __init__(self, records, files=None, broken=()):
        super().__init__("/data/x", "x")
        self.records, self.files, self.broken = records, files or {}, set(broken)
        self.closed = 0

    def list_split(self, split, problems):
        if split in self.broken:
            raise DataError(f"no {split} split")
        recs = self.records.get(split, [])
        return Listing(recs, sorted({r.seq for r in recs}))

    def read(self, rec, kind):
        return self.files[getattr(rec, kind)]

    def describe(self, rec=None, kind="color", name=""):
        return f"/data/x/{rec.name(kind) if rec is not None else name}"

    def close(self):
        self.closed += 1


def test_splits():
    assert SPLITS == ("train", "test")


def test_record_names_its_files():
    r = rec()
    assert r.name("color") == "a.png"
    assert r.name("depth") == "seq 2 frame 7 (depth)"
    assert r.qt is None


def test_records_are_frozen_and_comparable():
    assert rec() == rec() and hash(rec()) == hash(rec())
    with pytest.raises(AttributeError):
        rec().seq = 3


def test_problems_fail_raises_the_error():
    err = DataError("bad frame")
    with pytest.raises(DataError, match="^bad frame$"):
        Problems().report(err, "train", 1, 2, "f.png")


def test_problems_skip_records_entries():
    p = Problems("skip")
    p.report(DataError("bad frame"), "test", 1, None, "seq-01")
    p.report(DataError("other"), "train", None, None, "poses.txt:3")
    assert p.entries == [
        {"split": "test", "seq": 1, "frame": None, "file": "seq-01", "reason": "bad frame"},
        {"split": "train", "seq": None, "frame": None, "file": "poses.txt:3", "reason": "other"},
    ]


def test_inline_camera_pose_is_a_copy():
    qt = (1.0, 0.0, 0.0, 0.0, 0.5, -1.0, 2.0)
    q, t = Listed({}).camera_pose(rec(qt=qt))
    assert q.dtype == np.float64 and q.tolist() == [1.0, 0.0, 0.0, 0.0]
    assert t.tolist() == [0.5, -1.0, 2.0]
    q[0] = 9.0
    assert Listed({}).camera_pose(rec(qt=qt))[0][0] == 1.0


def test_no_pose_names_the_frame():
    with pytest.raises(DataError, match=r"^scene 'x': no pose for /data/x/a.png$"):
        Listed({}).camera_pose(rec())


def test_first_record_train_first():
    a, b = rec(split="train", frame=1), rec(split="test", frame=2)
    assert Listed({"train": [a], "test": [b]}).first_record() == a
    assert Listed({"test": [b]}).first_record() == b
    assert Listed({}).first_record() is None
    assert Listed({"test": [b]}, broken={"train"}).first_record() is None


def test_read_color_and_missing_depth():
    src = Listed({}, files={"a.png": b"PNG"})
    assert src.read_color(rec()) == b"PNG"
    with pytest.raises(
        DataError, match=r"^scene 'x': missing file /data/x/seq 2 frame 7 \(depth\)$"
    ):
        src.read_depth(rec())


def test_context_manager_closes_and_repr():
    src = Listed({})
    with src as entered:
        assert entered is src
    assert src.closed == 1
    assert repr(src) == "Listed('/data/x', 'x')"
    assert str(src.path) == "/data/x" and src.units == "m"


def test_pickling_drops_handles():
    class Handled(Listed):
        def _handle_keys(self):
            return ("handle",)

    src = Handled({"train": [rec()]})
    src.handle, src._pid = object(), 123
    state = src.__getstate__()
    assert state["handle"] is None and state["_pid"] is None
    assert state["records"] == {"train": [rec()]}
    assert src.handle is not None  # the source itself keeps its handle


def test_abstract():
    with pytest.raises(TypeError):
        SceneSource("/x", "x")
