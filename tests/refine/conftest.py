"""The refinement tests' reference set of the session's RGB-D scene (``depth_scene``, tests/conftest.py)."""

from __future__ import annotations

import pytest

#: Keypoints per image in these tests (the synthetic room gives fewer than 300 anyway).
KEYPOINTS = 300


@pytest.fixture(scope="session")
def depth_refs(depth_scene, tmp_path_factory):
    """A :class:`~hgloc.refine.ReferenceSet` of the scene, opened once (its own data copy)."""
    import shutil

    from hgloc.refine import ReferenceSet

    data, scene, _ = depth_scene
    copy = tmp_path_factory.mktemp("refine-refs") / "data"
    shutil.copytree(data, copy)
    return ReferenceSet.open(copy, scene, max_keypoints=KEYPOINTS, progress="off")
