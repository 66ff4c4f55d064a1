"""Every error case of docs/troubleshooting.md, run: a non-zero exit, a message, no traceback.

The commands are the rows of the doc's "Each error, as a command" table (issue 29, item 7).
Each runs in-process (``hgloc.cli.main.main``) on the session's tiny prepared scene; the
test fails on an exception escaping ``main`` (what a user sees as a traceback), on another
exit code than the row's, or on a message without the row's text.
"""

from __future__ import annotations

import json
import re
import shlex
import shutil

import numpy as np
import pytest

from hgloc.cli.main import main
from tests.data.scene_tree import png_bytes
from tests.helpers import REPO, tiny_checkpoint

DOC = REPO / "docs" / "troubleshooting.md"
SECTION = "## Each error, as a command"
ROW = re.compile(r"^\| (\d+) \| `([^`]+)` \| `([^`]+)` \|$")


def documented_cases() -> list[tuple[int, str, str]]:
    """Return ``(exit code, command, message)`` of every row of the doc's command table."""
    text = DOC.read_text(encoding="utf-8")
    assert SECTION in text, f"{DOC} lacks the section {SECTION!r}"
    body = text.split(SECTION, 1)[1].split("\n## ", 1)[0]
    rows = [line for line in body.splitlines() if line.startswith("| ") and "---" not in line]
    cases = [ROW.match(line) for line in rows[1:]]  # the first row is the header
    bad = [line for line, m in zip(rows[1:], cases) if m is None]
    assert not bad, f"{DOC}: rows not of the form | code | `command` | `message` |: {bad}"
    return [(int(m.group(1)), m.group(2), m.group(3)) for m in cases]


CASES = documented_cases()


@pytest.fixture(scope="module")
def names(tiny_data, tmp_path_factory) -> dict[str, str]:
    """The doc's capitalised names, made once: the inputs every command reads."""
    data, scene = tiny_data
    root = tmp_path_factory.mktemp("no-tracebacks")
    damaged, edited = root / "damaged", root / "edited"
    for copy in (damaged, edited):
        shutil.copytree(data / scene, copy / scene)
    shard = damaged / scene / "test-00000.h5"
    shard.write_bytes(shard.read_bytes()[:4096])
    manifest = edited / scene / "manifest.json"
    m = json.loads(manifest.read_text())
    m["splits"]["test"]["shards"][0]["file"] = "../../x.h5"
    manifest.write_text(json.dumps(m))
    (root / "file.txt").write_text("not anything hgloc reads\n")
    (root / "tiny.png").write_bytes(png_bytes(np.zeros((4, 6, 3), np.uint8)))
    ckpt = tiny_checkpoint(tiny_data, root / "ckpt.pt")
    return {
        "DATA": str(data),
        "SCENE": scene,
        "CKPT": str(ckpt),
        "FILE": str(root / "file.txt"),
        "TINY": str(root / "tiny.png"),
        "DAMAGED": str(damaged),
        "EDITED": str(edited),
    }


def _argv(command: str, names: dict[str, str], tmp: str) -> list[str]:
    words = shlex.split(command)
    assert words[0] == "hgloc", command
    subs = {**names, "TMP": tmp}
    pattern = re.compile(r"\b(" + "|".join(sorted(subs, key=len, reverse=True)) + r")\b")
    return [pattern.sub(lambda m: subs[m.group(1)], w) for w in words[1:]]


def test_the_doc_lists_every_command_with_usage_and_data_errors():
    commands = {shlex.split(c)[1] for _, c, _ in CASES}
    want = {"prepare", "train", "eval", "localize", "export", "synth", "views", "score"}
    assert want <= commands, sorted(want - commands)
    assert {1, 2} <= {code for code, _, _ in CASES}


@pytest.mark.parametrize(("code", "command", "message"), CASES, ids=[c for _, c, _ in CASES])
def test_each_documented_error_exits_with_its_message_and_no_traceback(
    names, tmp_path, capsys, code, command, message
):
    (tmp_path / "notsynth").mkdir()  # `synth TMP --scene notsynth --overwrite`: not hgloc's
    argv = _argv(command, names, str(tmp_path))
    try:
        got = main(argv)
    except SystemExit as exit_:  # argparse's usage errors
        got = exit_.code
    out = capsys.readouterr()
    err = out.err.strip()
    assert "Traceback" not in out.err + out.out, err
    assert got == code, f"{command}: exit {got}, the doc says {code}\n{err}"
    last = err.splitlines()[-1] if err else ""
    assert last.startswith("hgloc"), f"{command}: no one-line message on stderr: {err!r}"
    assert message in err, f"{command}: {message!r} not in {err!r}"
