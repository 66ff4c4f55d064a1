"""Docstrings and docs cannot drift: every cross-reference and module path they name resolves.

Sphinx-style roles in hgloc's docstrings (``:mod:`hgloc.x```, ``:func:`hgloc.x.f```,
``:class:`~hgloc.x.C```, ``:meth:``, ``:data:``, ``:attr:``, ``:exc:``) must name an object
that imports (a name without a dot is looked up in the module it is written in), and every
``hgloc.x.y`` dotted name and ``hgloc/x/y.py`` path in README.md and docs/*.md must exist.
"""

from __future__ import annotations

import ast
import builtins
import importlib
import inspect
import re
from pathlib import Path

import pytest

from tests.helpers import REPO

PACKAGE = REPO / "hgloc"
ROLE = re.compile(r":(mod|func|class|meth|data|attr|exc):`~?([A-Za-z_][\w.]*)`")
DOTTED = re.compile(r"(?<![\w./-])hgloc(?:\.[A-Za-z_]\w*)+")
PATH = re.compile(r"(?<![\w./-])hgloc/(?:[\w]+/)*[\w]+\.py\b")


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(REPO).with_suffix("")
        name = ".".join(rel.parts)
        out[name.removesuffix(".__init__")] = path
    return out


def _resolve(dotted: str) -> bool:
    """Whether ``dotted`` names a module, or an attribute chain of one (``hgloc.x.C.m``)."""
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                # a dataclass field or an instance attribute documented on its class
                fields = getattr(obj, "__dataclass_fields__", {})
                notes = getattr(obj, "__annotations__", {})
                return attr in fields or attr in notes or _instance_attribute(obj, attr)
            obj = getattr(obj, attr)
        return True
    return False


def _instance_attribute(obj, attr: str) -> bool:
    """Whether class ``obj`` sets ``self.<attr>`` (an attribute its docstring documents)."""
    if not isinstance(obj, type):
        return False
    try:
        source = inspect.getsource(obj)
    except (OSError, TypeError):
        return False
    return re.search(rf"\bself\.{re.escape(attr)}\b", source) is not None


def _docstrings(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    nodes = [tree] + [
        n
        for n in ast.walk(tree)
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
    ]
    for node in nodes:
        doc = ast.get_docstring(node, clean=False)
        if doc:
            yield node, doc


def _local(module: str, path: Path, name: str) -> bool:
    """Whether a bare ``name`` is the module's, one of its classes' or instances' attributes,
    or a builtin (``:exc:`ValueError```)."""
    if _resolve(f"{module}.{name}") or hasattr(builtins, name):
        return True
    mod = importlib.import_module(module)
    if any(isinstance(v, type) and hasattr(v, name) for v in vars(mod).values()):
        return True
    return re.search(rf"\bself\.{re.escape(name)}\b\s*(:[^=]*)?=", path.read_text()) is not None


def _broken_roles() -> list[str]:
    broken = []
    for module, path in _modules().items():
        for _node, doc in _docstrings(path):
            for _role, target in ROLE.findall(doc):
                if target.startswith("hgloc."):
                    ok = _resolve(target)
                elif "." not in target:
                    ok = _local(module, path, target)
                else:  # a relative chain (Class.method) or another package (torch.x)
                    head = target.split(".")[0]
                    ok = _resolve(f"{module}.{target}") or not hasattr(
                        importlib.import_module(module), head
                    )
                if not ok:
                    broken.append(f"{path.relative_to(REPO)}: {target}")
    return broken


def test_every_docstring_cross_reference_resolves():
    broken = _broken_roles()
    assert not broken, "docstring cross-references that name nothing:\n  " + "\n  ".join(broken)


DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


@pytest.mark.parametrize("doc", DOCS, ids=[d.name for d in DOCS])
def test_every_module_path_named_in_the_docs_exists(doc):
    text = doc.read_text(encoding="utf-8")
    if doc.name == "api.md":  # the changelog's "before" column names what is gone, on purpose
        text = text.split("## Changelog")[0]
    missing = sorted(
        {p for p in PATH.findall(text) if not (REPO / p).is_file()}
        | {d.rstrip(".") for d in DOTTED.findall(text) if not _resolve(d.rstrip("."))}
    )
    assert not missing, f"{doc.name} names what does not exist: {missing}"


def test_the_checks_find_what_they_are_for(tmp_path):
    assert _resolve("hgloc.geometry.matrix_to_pose") and _resolve("hgloc.core.atomic")
    assert not _resolve("hgloc.geometry.no_such_name") and not _resolve("hgloc.no_such_module")
    assert PATH.findall("see hgloc/core/atomic.py and hgloc/x.py") == [
        "hgloc/core/atomic.py",
        "hgloc/x.py",
    ]
    assert ROLE.findall(":func:`~hgloc.metrics.summarize`") == [("func", "hgloc.metrics.summarize")]
