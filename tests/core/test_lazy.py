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


def test_plugins_are_imported_once_and_a_failure_is_kept(tmp_path, monkeypatch):
    from hgloc.core import lazy

    (tmp_path / "toy_plugin_counter.py").write_text(
        "import builtins\nbuiltins.TOY_PLUGIN_IMPORTS = getattr(builtins, 'TOY_PLUGIN_IMPORTS', 0) + 1\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(lazy, "_LOADED", set())
    monkeypatch.setattr(lazy, "_ERRORS", {})
    monkeypatch.setenv("HGLOC_PLUGINS", " toy_plugin_counter , no_such_plugin_abc")
    lazy.load_plugins(strict=False)  # the failure recorded, not raised
    import builtins

    assert builtins.TOY_PLUGIN_IMPORTS == 1
    for _ in range(2):  # raised by every strict call, the good module not imported again
        with pytest.raises(ValueError, match="HGLOC_PLUGINS names 'no_such_plugin_abc'"):
            lazy.load_plugins()
    assert builtins.TOY_PLUGIN_IMPORTS == 1
    del builtins.TOY_PLUGIN_IMPORTS
