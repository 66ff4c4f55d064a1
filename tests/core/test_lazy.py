"""hgloc.core.lazy: package names resolved on first use (hgloc.data, hgloc.synth)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from hgloc.core.lazy import lazy_exports


def test_lazy_exports_resolve_on_demand_and_name_the_package():
    getattr_, names = lazy_exports("pkg", {"join": "os.path", "Path": "pathlib"})
    assert names == ["Path", "join"]
    import os.path
    import pathlib

    assert getattr_("join") is os.path.join and getattr_("Path") is pathlib.Path
    with pytest.raises(AttributeError, match="module 'pkg' has no attribute 'nope'"):
        getattr_("nope")


def test_importing_the_data_package_stays_light():
    code = (
        "import sys, hgloc.data, hgloc.synth\n"
        "assert 'h5py' not in sys.modules and 'torchvision' not in sys.modules\n"
        "from hgloc.data import ShardDataset\n"
        "assert 'h5py' in sys.modules and sorted(hgloc.data.__all__) == hgloc.data.__all__\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
