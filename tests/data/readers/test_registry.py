"""The format registry: every built-in format registered, lookups, detection of a plug-in,
and no format-name comparison above the readers."""

import contextlib
import re
from pathlib import Path

import pytest

from hgloc.core import lazy
from hgloc.core.errors import DataError
from hgloc.data.readers import registry
from hgloc.data.readers.formats import (
    FORMATS,
    check_options,
    detect_format,
    format_names,
    format_table,
    formats,
    get_format,
    open_sources,
)
from hgloc.data.readers.registry import (
    FormatDescriptor,
    Selection,
    register_format,
    unregister_format,
)

BUILTIN = ("7scenes", "cambridge", "colmap", "poses", "12scenes")
PACKAGE = Path(registry.__file__).resolve().parents[2]  # hgloc/
READERS = PACKAGE / "data" / "readers"


@pytest.fixture
def toy():
    """A plug-in format found by a marker file, removed again after the test."""
    desc = FormatDescriptor(
        name="toyfmt",
        title="Toy",
        what="toy scenes (TOY.txt)",
        markers=("TOY.txt",),
        find_scenes=lambda root: sorted(p.name for p in Path(root).iterdir() if p.is_dir()),
        open_scene=lambda root, name: contextlib.nullcontext(f"{root}/{name}"),
        missing="folders <scene>/ holding TOY.txt",
    )
    register_format(desc)
    yield desc
    unregister_format("toyfmt")


def test_every_builtin_format_is_registered_in_order():
    assert format_names() == BUILTIN
    assert tuple(FORMATS) == BUILTIN and FORMATS == BUILTIN and repr(FORMATS) == repr(BUILTIN)
    assert [f.name for f in formats()] == list(BUILTIN)
    for desc in formats():
        assert callable(desc.open) and desc.what and desc.title
        assert desc.options <= set(registry.OPTIONS)
    assert [f.name for f in formats() if f.has_depth] == ["7scenes", "12scenes"]
    assert [f.name for f in formats() if not f.test_split] == ["colmap", "poses"]
    assert get_format("7scenes").truth == ("original", "dslam") and get_format("7scenes").paper
    assert get_format("12scenes").frame_name(0, 178) == "data/frame-000178.color.jpg"


@pytest.mark.parametrize(
    "call",
    [
        lambda: get_format("kitti"),
        lambda: check_options("kitti", depth=True),
        lambda: open_sources("kitti", Selection(), contextlib.ExitStack()),
    ],
)
def test_an_unknown_format_names_the_valid_ones(call):
    with pytest.raises(ValueError, match="unknown format 'kitti': expected one of ") as err:
        call()
    assert all(name in str(err.value) for name in BUILTIN)


def test_registering_twice_or_a_bad_descriptor_is_refused(toy):
    with pytest.raises(ValueError, match="'toyfmt' is already registered"):
        register_format(toy)
    assert register_format(toy, replace=True) is toy and format_names()[-1] == "toyfmt"
    with pytest.raises(ValueError, match="unknown option"):
        FormatDescriptor(name="x", title="X", what="x", open=print, options={"colour"})
    with pytest.raises(ValueError, match="give open, or find_scenes and open_scene"):
        FormatDescriptor(name="x", title="X", what="x")
    with pytest.raises(ValueError, match="plain word"):
        FormatDescriptor(name="a/b", title="X", what="x", open=print)


def test_a_registered_format_is_a_choice_detected_and_opened(toy, tmp_path):
    assert "toyfmt" in FORMATS and FORMATS[-1] == "toyfmt"
    (tmp_path / "room").mkdir()
    (tmp_path / "room" / "TOY.txt").write_text("")
    assert detect_format(tmp_path) == "toyfmt"  # a folder of scenes
    assert detect_format(tmp_path / "room") == "toyfmt"  # one scene
    with contextlib.ExitStack() as stack:
        assert open_sources("toyfmt", Selection(root=tmp_path), stack) == [f"{tmp_path}/room"]
    with pytest.raises(ValueError, match="--depth does not apply to --format toyfmt"):
        check_options("toyfmt", depth=True)
    (tmp_path / "room" / "TestSplit.txt").write_text("")  # now 7-Scenes as well
    with pytest.raises(DataError, match="toy scenes .TOY.txt.: room") as err:
        detect_format(tmp_path)
    assert "--format 7scenes|toyfmt" in str(err.value)


def test_a_detect_function_and_the_expected_list(tmp_path):
    found = FormatDescriptor(
        name="toyfmt",
        title="Toy",
        what="a toy list (toy.lst)",
        open=lambda desc, sel, stack: [],
        detect=lambda root: [str(root / "toy.lst")] if (root / "toy.lst").is_file() else [],
    )
    register_format(found)
    try:
        with pytest.raises(DataError, match=r"expected .*; a toy list \(toy.lst\)$"):
            detect_format(tmp_path)
        (tmp_path / "toy.lst").write_text("")
        assert detect_format(tmp_path) == "toyfmt"
    finally:
        unregister_format("toyfmt")
    assert format_names() == BUILTIN


def _comparison(names) -> re.Pattern:
    """A comparison of a string literal with one of ``names`` (``==``, ``!=``, ``in``, case)."""
    lit = "[\"'](?:" + "|".join(map(re.escape, names)) + ")[\"']"
    return re.compile(
        rf"[=!]=\s*{lit}|{lit}\s*[=!]=|{lit}\s+(?:not\s+)?in\b"
        rf"|\bin\s*[(\[{{]\s*{lit}|\bcase\s+{lit}"
    )


def test_the_pattern_finds_the_comparisons_it_is_for():
    pattern = _comparison(BUILTIN)
    for line in [
        'if fmt == "7scenes":',
        "x != '12scenes'",
        'if layout in ("colmap", "poses")',
        '"cambridge" not in seen',
        "case 'poses':",
        'a == "12scenes" and b',
    ]:
        assert pattern.search(line), line
    for line in ['for key in ("root", "out", "poses")', 'name="7scenes",', '{"7scenes": f}']:
        assert not pattern.search(line), line


def test_no_format_name_is_compared_outside_the_readers():
    """Above the readers a format is asked through its descriptor (``fmt.has_depth``...)."""
    pattern = _comparison(format_names())
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if READERS in path.parents:
            continue
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if pattern.search(line.split("#")[0]):
                found.append(f"{path.relative_to(PACKAGE.parent)}:{number}: {line.strip()}")
    assert found == [], "compare descriptors, not names:\n" + "\n".join(found)


def test_the_docs_table_is_the_registry():
    docs = (PACKAGE.parent / "docs" / "data-format.md").read_text()
    table = format_table()
    assert table in docs, "docs/data-format.md: paste hgloc.data.readers.formats.format_table()"
    assert all(f"| `{name}` |" in table for name in BUILTIN)


def test_hgloc_plugins_register_formats(tmp_path, monkeypatch):
    (tmp_path / "toy_plugin_fmt.py").write_text(
        "from hgloc.data.readers.registry import FormatDescriptor, register_format\n"
        "register_format(FormatDescriptor(name='plugfmt', title='Plug', what='plug (p.txt)',\n"
        "                                 open=lambda desc, sel, stack: []))\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(lazy, "_LOADED", set())
    monkeypatch.setenv("HGLOC_PLUGINS", "toy_plugin_fmt")
    try:
        assert "plugfmt" in FORMATS and get_format("plugfmt").title == "Plug"
    finally:
        unregister_format("plugfmt")
    monkeypatch.setattr(lazy, "_LOADED", set())
    monkeypatch.setenv("HGLOC_PLUGINS", "no_such_module_xyz")
    assert tuple(FORMATS) == BUILTIN  # the choices a parser is built with: no error yet
    with pytest.raises(ValueError, match="HGLOC_PLUGINS names 'no_such_module_xyz'"):
        format_names()  # every lookup says it (hgloc prepare: a usage error, exit 2)
