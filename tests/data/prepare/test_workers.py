"""Decoding frames for prepare: what a result holds, errors as results, in order."""

from __future__ import annotations

import io
import os

import numpy as np
from PIL import Image

from hgloc.core.errors import DataError
from hgloc.data.prepare.workers import Runner, ShardOptions
from hgloc.data.readers.base import FrameRecord, Listing, SceneSource


def png(h, w, value) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.full((h, w, 3), value, np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


class Memory(SceneSource):
    dataset, layout = "test", "memory"

    def __init__(self, files):
        super().__init__("/m", "mem")
        self.files = files

    def list_split(self, split, problems):
        return Listing([], [])

    def read(self, rec, kind):
        if getattr(rec, kind) not in self.files:
            raise DataError(f"missing file {getattr(rec, kind)}")
        return self.files[getattr(rec, kind)]

    def describe(self, rec=None, kind="color", name=""):
        return f"/m/{rec.name(kind) if rec else name}"


def rec(i, color, qt=(1.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0)) -> FrameRecord:
    return FrameRecord("mem", "train", 1, i, color, None, None, ("-", "-", "-"), qt=qt)


def test_options_defaults():
    assert ShardOptions() == ShardOptions(size=256, compression="none", depth=False)


def test_in_process_results_in_order():
    src = Memory({"a.png": png(8, 12, 10), "b.png": png(8, 12, 200)})
    runner = Runner(src, ShardOptions(size=4), workers=0)
    a, b = list(runner([rec(0, "a.png"), rec(1, "b.png")]))
    assert a["error"] is None and a["rec"].frame == 0 and b["rec"].frame == 1
    assert a["image"].shape == (4, 6, 3) and a["image"].dtype == np.uint8
    assert a["source_size"] == (8, 12)
    assert (a["image"] == 10).all() and (b["image"] == 200).all()
    assert a["q"].dtype == np.float32 and a["q"].tolist() == [1.0, 0.0, 0.0, 0.0]
    assert a["t"].tolist() == [1.0, 2.0, 3.0]
    assert a["sum"].tolist() == [10 * 24] * 3 and a["sumsq"].tolist() == [100 * 24] * 3
    assert "depth" not in a
    runner.close()


def test_errors_are_results_naming_the_scene_and_file():
    src = Memory({"bad.png": b"not an image", "a.png": png(8, 8, 0)})
    runner = Runner(src, ShardOptions(size=4), workers=0)
    missing, bad, nopose = runner([rec(0, "gone.png"), rec(1, "bad.png"), rec(2, "a.png", qt=None)])
    assert missing == {
        "rec": rec(0, "gone.png"),
        "error": "scene 'mem': missing file gone.png",
        "file": "gone.png",
    }
    assert bad["error"].startswith("scene 'mem': /m/bad.png") and bad["file"] == "bad.png"
    assert nopose["error"] == "scene 'mem': no pose for /m/a.png"
    assert nopose["file"] == "seq 1 frame 2 (pose)"


def test_workers_default_to_the_cores():
    assert Runner(Memory({}), ShardOptions(), None).workers == len(os.sched_getaffinity(0))
    assert Runner(Memory({}), ShardOptions(), 0).workers == 0
