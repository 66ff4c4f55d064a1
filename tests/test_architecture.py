"""The package's shape: the import layers hold, no module reaches itself through a cycle,
and every public name of docs/api.md's table imports from the home it gives."""

from __future__ import annotations

import ast
import importlib
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "hgloc"


def _modules() -> dict[str, Path]:
    mods = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        mods[name] = path
    return mods


def import_graph() -> dict[str, set[str]]:
    """Return module -> the hgloc modules it imports, at any depth of the file (functions too)."""
    mods = _modules()
    graph = {m: set() for m in mods}
    for name, path in mods.items():
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            for target in targets:
                # `from pkg import module` names a module; `import pkg` runs only pkg/__init__.
                if target in mods and target != name:
                    graph[name].add(target)
    return graph


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Return one cycle per strongly connected component with more than one module."""
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []
    counter = [0]
    sys.setrecursionlimit(max(10000, sys.getrecursionlimit()))

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def test_cycle_finder_finds_a_planted_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert find_cycles(graph) == [["a", "b", "c"]]
    assert find_cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
    assert find_cycles(import_graph()) == []


def test_no_function_level_imports_of_hgloc():
    # docs/architecture.md: hgloc modules are imported at the top of a file, where the
    # layers contract sees them; only optional third-party packages are imported late.
    late = []
    for name, path in _modules().items():
        tree = ast.parse(path.read_text())
        for fn in ast.walk(tree):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            for node in ast.walk(fn):
                if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("hgloc"):
                    late.append(f"{name}:{node.lineno}")
                elif isinstance(node, ast.Import) and any(
                    a.name.startswith("hgloc") for a in node.names
                ):
                    late.append(f"{name}:{node.lineno}")
    assert late == []


def test_import_layers_contract():
    exe = shutil.which("lint-imports") or str(Path(sys.executable).parent / "lint-imports")
    if not Path(exe).exists():
        pytest.skip("import-linter is not installed (pip install -e '.[dev]')")
    proc = subprocess.run(
        [exe, "--no-cache"], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert "0 broken" in proc.stdout


def test_layers_cover_every_top_level_module():
    text = (ROOT / "pyproject.toml").read_text()
    layers = re.search(r'containers = \["hgloc"\]\nlayers = \[(.*?)\]', text, re.S).group(1)
    listed = {n.strip() for line in re.findall(r'"([^"]+)"', layers) for n in line.split("|")}
    top = {p.stem if p.is_file() else p.name for p in PACKAGE.iterdir()}
    top = {n for n in top if n not in ("__init__", "__pycache__") and not n.startswith(".")}
    assert top == listed


_API_ROW = re.compile(r"^\| `(hgloc[\w.]*)` \| (.+?) \|$", re.M)


def _api_table() -> list[tuple[str, str]]:
    text = (ROOT / "docs" / "api.md").read_text()
    section = text[text.index("## Where every public name lives") :]
    section = section[: section.index("\n## ", 3)] if "\n## " in section[3:] else section
    rows = []
    for module, names in _API_ROW.findall(section):
        rows += [(module, n) for n in re.findall(r"`(\w+)`", names)]
    return rows


def test_api_table_names_import_from_their_home():
    rows = _api_table()
    assert len(rows) > 60
    missing = []
    for module, name in rows:
        mod = importlib.import_module(module)
        if not hasattr(mod, name):
            missing.append(f"{module}.{name}")
        elif name not in getattr(mod, "__all__", [name]):
            missing.append(f"{module}.{name} (not in __all__)")
    assert missing == []


def test_every_public_object_has_one_home():
    # A function or class listed in two modules' __all__ is a re-export (an alias of a
    # moved name). The package facades are the exception by design: hgloc.models (what users
    # build with), hgloc.refine (the refinement library's names), hgloc.inference (the pose estimator) and the lazily
    # resolved names of hgloc.data and hgloc.synth.
    homes: dict[int, list[str]] = {}
    for name in sorted(_modules()):
        facades = ("hgloc.models", "hgloc.data", "hgloc.synth", "hgloc.refine", "hgloc.inference")
        if name in facades or name.endswith("__main__"):
            continue
        mod = importlib.import_module(name)
        for attr in getattr(mod, "__all__", []):
            obj = getattr(mod, attr, None)
            if callable(obj) and not isinstance(obj, type(len)):
                homes.setdefault(id(obj), []).append(f"{name}.{attr}")
    shared = [where for where in homes.values() if len(where) > 1]
    assert shared == []
