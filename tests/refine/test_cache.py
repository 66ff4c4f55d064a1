"""The reference feature cache file: round trip, another scene, stale, foreign files."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from hgloc.core.errors import DataError, HglocError
from hgloc.refine.cache import cache_path, is_cache, read_cache, write_cache

SETTINGS = {"features": "sift", "max_keypoints": 100, "edge": 0.05}


def _arrays():
    return {
        "offsets": np.array([0, 2, 3]),
        "keypoints": np.ones((3, 2), np.float32),
        "descriptors": np.zeros((3, 128), np.float16),
        "points": np.ones((3, 3), np.float32),
        "seq": np.array([1, 1]),
        "frame": np.array([0, 1]),
    }


def _write(path, scene="room", fingerprint="abc", **settings):
    return write_cache(
        path, {"scene": scene, "data_fingerprint": fingerprint, **SETTINGS, **settings}, _arrays()
    )


def test_round_trip_beside_the_shards(tmp_path):
    path = cache_path(tmp_path, "room", "sift", 100)
    assert path == tmp_path / "room" / "features-sift-100.h5"
    path.parent.mkdir()
    _write(path)
    assert is_cache(path) and not list(path.parent.glob(".*tmp*"))
    got = read_cache(path, "room", "abc", SETTINGS)
    assert all(np.array_equal(got[k], v) for k, v in _arrays().items())
    assert got["descriptors"].dtype == np.float16


def test_stale_data_or_settings_give_none(tmp_path):
    path = tmp_path / "c.h5"
    _write(path)
    assert read_cache(path, "room", "other", SETTINGS) is None
    assert read_cache(path, "room", "abc", {**SETTINGS, "max_keypoints": 200}) is None
    assert read_cache(path, "room", "abc", {**SETTINGS, "edge": 0.1}) is None
    with h5py.File(path, "a") as f:
        f.attrs["version"] = 99
    assert read_cache(path, "room", "abc", SETTINGS) is None


def test_a_cache_of_another_scene_is_refused(tmp_path):
    path = tmp_path / "c.h5"
    _write(path, scene="kitchen")
    with pytest.raises(
        DataError, match=r"c\.h5: a reference feature cache of scene 'kitchen', not 'room'"
    ):
        read_cache(path, "room", "abc", SETTINGS)


def test_foreign_files_are_neither_read_nor_replaced(tmp_path):
    path = tmp_path / "c.h5"
    path.write_text("my notes")
    with pytest.raises(DataError, match="not a reference feature cache"):
        read_cache(path, "room", "abc", SETTINGS)
    with pytest.raises(HglocError):
        _write(path)
    assert path.read_text() == "my notes"


def test_a_read_only_folder_is_a_named_error_and_leaves_nothing(tmp_path, monkeypatch):
    from hgloc.refine import cache

    real = h5py.File

    def read_only(name, mode="r", *args, **kwargs):
        if mode != "r":
            raise PermissionError(13, "Permission denied")
        return real(name, mode, *args, **kwargs)

    monkeypatch.setattr(cache.h5py, "File", read_only)
    with pytest.raises(DataError, match=r"c\.h5: cannot write the reference feature cache"):
        _write(tmp_path / "c.h5")
    assert list(tmp_path.iterdir()) == []
