"""The Python examples in docs/ run as written."""

from __future__ import annotations

import re

import pytest

from tests.helpers import REPO

DOCS = REPO / "docs"
_BLOCK = re.compile(r"```python\n(.*?)```", re.DOTALL)


def _blocks(name: str) -> list[str]:
    return _BLOCK.findall((DOCS / name).read_text())


@pytest.mark.parametrize("name", ["conventions.md", "api.md"])
def test_doc_examples_run(name, tmp_path, monkeypatch):
    blocks = _blocks(name)
    assert blocks, f"docs/{name} has no python example"
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for block in blocks:  # blocks of one page share a namespace, like a notebook
        exec(compile(block, f"docs/{name}", "exec"), namespace)
