"""One scene's preparation: shards and manifest, shard reuse, stale shards, skipped frames.

The scene is a small in-memory source (PNG bytes and inline poses); prepare() as a whole is
in test_pipeline.py.
"""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from hgloc.core.errors import DataError
from hgloc.data.prepare.scene_job import SceneJob, Settings
from hgloc.data.prepare.schema import MANIFEST_NAME, load_manifest
from hgloc.data.prepare.workers import ShardOptions
from hgloc.data.readers.base import FrameRecord, Listing, SceneSource


def png(h, w, value) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.full((h, w, 3), value, np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


class Memory(SceneSource):
    """Frames ``{split: [(seq, frame, name)]}``; every image 8x12 unless ``sizes`` says."""

    dataset, layout = "test", "memory"

    def __init__(self, path, frames, sizes=None):
        super().__init__(path, "mem")
        self.frames, self.sizes = frames, sizes or {}

    def list_split(self, split, problems):
        recs = [
            FrameRecord(
                "mem",
                split,
                s,
                f,
                n,
                None,
                None,
                (f"{n}-stamp", "-", "-"),
                qt=(1.0, 0.0, 0.0, 0.0, float(f), 0.0, 0.0),
            )
            for s, f, n in self.frames.get(split, [])
        ]
        return Listing(recs, sorted({r.seq for r in recs}))

    def read(self, rec, kind):
        h, w = self.sizes.get(rec.color, (8, 12))
        return png(h, w, 10 * rec.frame)

    def describe(self, rec=None, kind="color", name=""):
        return f"mem:{rec.color if rec else name}"


FRAMES = {"train": [(1, f, f"t{f}.png") for f in range(5)], "test": [(2, 0, "q0.png")]}


def settings(**kw) -> Settings:
    base = dict(
        opts=ShardOptions(size=4), workers=0, frames_per_shard=2, on_error="fail", progress="off"
    )
    return Settings(**{**base, **kw})


def run(tmp_path, frames=FRAMES, sizes=None, **kw):
    out = tmp_path / "out" / "mem"
    out.mkdir(parents=True, exist_ok=True)
    return SceneJob(Memory(tmp_path, frames, sizes), out, settings(**kw)).run()


def shard_files(tmp_path):
    return sorted(p.name for p in (tmp_path / "out" / "mem").glob("*.h5"))


def test_writes_shards_and_the_manifest(tmp_path):
    path = run(tmp_path)
    assert path == tmp_path / "out" / "mem" / MANIFEST_NAME
    assert shard_files(tmp_path) == [
        "test-00000.h5",
        "train-00000.h5",
        "train-00001.h5",
        "train-00002.h5",
    ]
    m = load_manifest(tmp_path / "out", "mem")
    assert (m["scene"], m["dataset"], m["skipped"]) == ("mem", "test", [])
    assert m["image_size"] == [4, 6] and m["source_image_size"] == [8, 12]
    assert m["splits"]["train"]["frames"] == 5 and m["splits"]["train"]["sequences"] == [1]
    assert [s["frames"] for s in m["splits"]["train"]["shards"]] == [2, 2, 1]
    assert m["splits"]["test"]["sequences"] == [2]
    assert m["options"]["frames_per_shard"] == 2 and m["options"]["size"] == 4
    assert m["source"] == {"path": str(tmp_path.resolve()), "layout": "memory"}
    # frames 0, 10, ..., 40 grey: the mean is their average on the 0..1 scale
    assert m["mean"] == pytest.approx([20 / 255] * 3, abs=1e-6)


def test_unchanged_shards_are_reused(tmp_path):
    run(tmp_path)
    shard = tmp_path / "out" / "mem" / "train-00001.h5"
    before = shard.stat().st_ino, shard.stat().st_mtime_ns
    run(tmp_path)
    assert (shard.stat().st_ino, shard.stat().st_mtime_ns) == before


def test_other_options_rebuild_the_shards(tmp_path):
    frames = {"train": FRAMES["train"][:2], "test": FRAMES["test"]}
    run(tmp_path, frames=frames)
    shard = tmp_path / "out" / "mem" / "train-00000.h5"
    before = shard.stat().st_ino, shard.stat().st_mtime_ns
    run(tmp_path, frames=frames, opts=ShardOptions(size=2))  # another fingerprint
    assert (shard.stat().st_ino, shard.stat().st_mtime_ns) != before
    assert load_manifest(tmp_path / "out", "mem")["image_size"] == [2, 3]


def test_shards_no_longer_listed_are_removed(tmp_path):
    run(tmp_path)
    fewer = {"train": FRAMES["train"][:2], "test": FRAMES["test"]}
    run(tmp_path, frames=fewer)
    assert shard_files(tmp_path) == ["test-00000.h5", "train-00000.h5"]


def test_a_file_in_the_way_is_refused_before_any_work(tmp_path):
    (tmp_path / "out" / "mem").mkdir(parents=True)
    (tmp_path / "out" / "mem" / "train-00001.h5").write_text("mine")
    with pytest.raises(Exception, match=r"train-00001.h5: exists and is not an hgloc shard"):
        run(tmp_path)
    assert shard_files(tmp_path) == ["train-00001.h5"]


def test_no_train_frame(tmp_path):
    with pytest.raises(
        DataError,
        match=r"^scene 'mem': no usable train frame, cannot compute "
        "image statistics$",
    ):
        run(tmp_path, frames={"train": [], "test": FRAMES["test"]})


def test_an_image_of_another_size(tmp_path):
    sizes = {"t3.png": (6, 12)}
    with pytest.raises(
        DataError,
        match=r"^scene 'mem': mem:t3.png: image size 12x6 differs from "
        r"the scene's 12x8 \(width x height\)$",
    ):
        run(tmp_path, sizes=sizes)
    run(tmp_path, sizes=sizes, on_error="skip")
    m = load_manifest(tmp_path / "out", "mem")
    assert m["splits"]["train"]["frames"] == 4
    (entry,) = m["skipped"]
    assert {k: entry[k] for k in ("split", "seq", "frame", "file")} == {
        "split": "train",
        "seq": 1,
        "frame": 3,
        "file": "t3.png",
    }
    assert "differs from the scene's 12x8" in entry["reason"]
