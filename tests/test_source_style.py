"""The source's own rules that ruff cannot check: the formatter switched off only with a reason."""

from __future__ import annotations

import ast
import io
import re
import subprocess
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PRAGMA = re.compile(r"#\s*fmt:\s*(skip|off)\b")  # in a comment token, not in a string
#: A pragma's reason: a comment on the line above that starts with ``# table:`` and says why
#: the layout carries meaning (the paper's Table 1, a calibration matrix).
REASON = re.compile(r"^\s*# table: \S")


def _python_files() -> list[Path]:
    out = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "*.py"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    return [ROOT / line for line in out.splitlines() if (ROOT / line).is_file()]


def unexplained_pragmas(lines: list[str]) -> list[int]:
    """1-based line numbers of ``# fmt: skip|off`` without a ``# table:`` reason above."""
    tokens = tokenize.generate_tokens(io.StringIO("\n".join(lines) + "\n").readline)
    pragmas = sorted(
        {t.start[0] for t in tokens if t.type == tokenize.COMMENT and PRAGMA.search(t.string)}
    )
    return [n for n in pragmas if not (n > 1 and REASON.match(lines[n - 2]))]


def test_the_checker_tells_a_reason_from_none():
    assert unexplained_pragmas(["x = [1,  2]  # fmt: skip"]) == [1]
    assert unexplained_pragmas(["# fmt: off", "x = 1", "# fmt: on"]) == [1]
    assert unexplained_pragmas(["# table: Table 1's columns", "x = [1,  2]  # fmt: skip"]) == []
    assert unexplained_pragmas(["y = 1", "x = '# fmt: skip'"]) == []  # a string, not a pragma


def test_the_formatter_is_switched_off_only_for_a_table_with_its_reason():
    found = [
        f"{path.relative_to(ROOT)}:{n}"
        for path in _python_files()
        for n in unexplained_pragmas(path.read_text(encoding="utf-8").splitlines())
    ]
    assert not found, (
        "`# fmt: skip`/`# fmt: off` only where alignment carries meaning, with a "
        f"`# table: <why>` comment on the line above: {found}"
    )


def _public_modules() -> list[Path]:
    return sorted(
        p
        for p in (ROOT / "hgloc").rglob("*.py")
        if not any(
            part.startswith("_") and part not in ("__init__.py", "__main__.py")
            for part in p.relative_to(ROOT).parts
        )
    )


def _parameters(fn: ast.FunctionDef | ast.AsyncFunctionDef, method: bool) -> list[str]:
    a = fn.args
    names = [x.arg for x in (*a.posonlyargs, *a.args, *a.kwonlyargs)]
    if method and names and names[0] in ("self", "cls"):
        names = names[1:]
    names += [x.arg for x in (a.vararg, a.kwarg) if x is not None]
    return names


def functions_without_args(source: str) -> list[str]:
    """Public functions and methods (``__init__`` included) with parameters and no ``Args:``.

    Public: the name has no leading underscore, nor does its class. ruff's D417 then checks
    that the section names every parameter.
    """
    found = []

    def visit(body, owner: str | None) -> None:
        for node in body:
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                visit(node.body, node.name)
            elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                if node.name.startswith("_") and node.name != "__init__":
                    continue
                if node.name == "__init__" and owner is None:
                    continue
                if any(getattr(d, "id", None) == "overload" for d in node.decorator_list):
                    continue
                if not _parameters(node, owner is not None):
                    continue
                if not re.search(r"^\s*Args:\s*$", ast.get_docstring(node) or "", re.M):
                    found.append(f"{node.lineno}:{owner + '.' if owner else ''}{node.name}")

    visit(ast.parse(source).body, None)
    return found


def test_the_args_checker_finds_an_undocumented_parameter():
    src = '''
def f(x):
    """Do."""
def g(x):
    """Do.

    Args:
        x: the thing.
    """
def _h(x):
    """Private."""
class C:
    def __init__(self, n):
        """Build."""
    def m(self):
        """No parameters."""
    def k(self, y):
        """Do.

        Args:
            y: the other thing.
        """
'''
    assert functions_without_args(src) == ["2:f", "13:C.__init__"]


def test_every_public_function_with_parameters_has_an_args_section():
    found = [
        f"{path.relative_to(ROOT)}:{entry}"
        for path in _public_modules()
        for entry in functions_without_args(path.read_text(encoding="utf-8"))
    ]
    assert not found, f"{len(found)} public functions without an `Args:` section: {found}"


if __name__ == "__main__":  # python tests/test_source_style.py [PATH ...]: what is still missing
    import sys

    wanted = [ROOT / a for a in sys.argv[1:]] or [ROOT / "hgloc"]
    for path in _public_modules():
        if any(path == w or w in path.parents for w in (w.resolve() for w in wanted)):
            for entry in functions_without_args(path.read_text(encoding="utf-8")):
                print(f"{path.relative_to(ROOT)}:{entry}")
