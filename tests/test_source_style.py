"""The source's own rules that ruff cannot check: the formatter switched off only with a reason."""

from __future__ import annotations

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
