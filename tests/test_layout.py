"""Every module with logic has a unit-test file at its mirrored path (docs/architecture.md).

``hgloc/<path>/<module>.py`` -> ``tests/<path>/test_<module>.py``, for every module that
defines a function or a class (found with :mod:`ast`, nothing is imported). Exceptions are
listed in :data:`EXEMPT`, each with its reason.
"""

from __future__ import annotations

import ast
from pathlib import Path

from tests.helpers import REPO

PACKAGE = REPO / "hgloc"

#: Modules without a mirrored test file, relative to hgloc/, and why. Every package's
#: ``__init__.py`` (re-exports; the logic of ``data/readers/sevenscenes/__init__.py`` and
#: ``data/readers/twelvescenes/__init__.py`` is tested in ``tests/data/readers/
#: test_sevenscenes.py`` and ``test_twelvescenes.py``) and ``__main__.py`` (``python -m hgloc``,
#: run by tests/e2e) are exempt by rule, not listed here.
EXEMPT: dict[str, str] = {}


def has_logic(path: Path) -> bool:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    kinds = (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)
    return any(isinstance(node, kinds) for node in ast.walk(tree))


def mirrored(rel: Path) -> Path:
    return REPO / "tests" / rel.parent / f"test_{rel.name}"


def test_every_module_with_logic_has_a_test_file():
    modules = sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)
    rels = {p.relative_to(PACKAGE).as_posix() for p in modules}
    unknown = sorted(set(EXEMPT) - rels)
    assert not unknown, f"EXEMPT names modules that do not exist: {unknown}"
    missing = []
    for path in modules:
        rel = path.relative_to(PACKAGE)
        if path.name in ("__init__.py", "__main__.py") or rel.as_posix() in EXEMPT:
            continue
        # the file check first: only modules without a test file are parsed
        if not mirrored(rel).is_file() and has_logic(path):
            missing.append(f"hgloc/{rel.as_posix()} -> {mirrored(rel).relative_to(REPO)}")
    assert not missing, (
        "modules with functions or classes but no test file at the mirrored path (add one, "
        "or an entry with its reason to EXEMPT in tests/test_layout.py):\n  " + "\n  ".join(missing)
    )
