"""The session's RGB-D scene for the refinement tests: the synthetic room prepared with depth."""

from __future__ import annotations

import pytest

#: Keypoints per image in these tests (the synthetic room gives fewer than 300 anyway).
KEYPOINTS = 300


@pytest.fixture(scope="session")
def depth_scene(tmp_path_factory):
    """``(data_dir, scene, raw_dir)``: 120x160 renders stored at that size, with registered depth.

    Two training sequences of 10 frames and one test sequence of 6; the read-only prepared
    folder (tests that write a cache copy the scene first, :func:`copy_scene`).
    """
    from hgloc.data.prepare.config import PrepareConfig
    from hgloc.data.prepare.pipeline import prepare
    from hgloc.synth import synth_scene

    root = tmp_path_factory.mktemp("refine")
    synth_scene(root / "raw", scene="refroom", train_seqs=(1, 2), test_seqs=(3,), frames=10,
                seed=0, image_size=(120, 160), progress=False)  # fmt: skip
    prepare(PrepareConfig(root=root / "raw", out=root / "data", workers=0, image_size=120,
                          depth=True, progress=False))  # fmt: skip
    return root / "data", "refroom", root / "raw"


@pytest.fixture(scope="session")
def depth_refs(depth_scene, tmp_path_factory):
    """A :class:`~hgloc.refine.ReferenceSet` of the scene, opened once (its own data copy)."""
    import shutil

    from hgloc.refine import ReferenceSet

    data, scene, _ = depth_scene
    copy = tmp_path_factory.mktemp("refine-refs") / "data"
    shutil.copytree(data, copy)
    return ReferenceSet.open(copy, scene, max_keypoints=KEYPOINTS, progress="off")
