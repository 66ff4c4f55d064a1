"""hgloc.core.ownership: the record of what hgloc wrote, not the file's shape, decides what it replaces."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from hgloc.core.errors import HglocError
from hgloc.core.ownership import (
    RECORD_NAME,
    check_owned,
    is_recorded,
    read_record,
    record_outputs,
    remove_recorded,
    write_recorded,
)


def test_record_makes_ownership_not_the_shape(tmp_path):
    ours = write_recorded(tmp_path / "estimates.txt", lambda p: p.write_text("a 1 0 0 0 0 0 0\n"))
    assert is_recorded(ours) and set(read_record(tmp_path)) == {"estimates.txt"}
    rec = json.loads((tmp_path / RECORD_NAME).read_text())
    assert rec["version"] == 1 and rec["files"]["estimates.txt"]["size"] == ours.stat().st_size
    write_recorded(ours, lambda p: p.write_text("b 1 0 0 0 0 0 0\n"))  # a rerun
    assert ours.read_text().startswith("b") and is_recorded(ours)
    published = tmp_path / "published.txt"  # same shape, not written by hgloc
    published.write_text("a 1 0 0 0 0 0 0\n")
    ours.write_text("b 1 0 0 0 0 0 1\n")  # the user edited hgloc's file: now theirs
    assert not is_recorded(published) and not is_recorded(ours)
    with pytest.raises(HglocError) as err:
        check_owned([ours, published, tmp_path / "new.txt"], what="an eval output")
    msg = str(err.value)
    assert msg.startswith(f"2 files exist that are not an eval output: {ours}, {published}")
    assert (
        "remove them or pick another --out" in msg
        and "an hgloc from before that record has none" in msg
    )
    with pytest.raises(HglocError, match="estimates.txt: exists and is not"):
        write_recorded(ours, lambda p: p.write_text("c"))
    assert ours.read_text() == "b 1 0 0 0 0 0 1\n"


def test_folder_without_record_is_foreign_and_damaged_record_is_named(tmp_path):
    old = tmp_path / "summary.json"  # written by an hgloc that kept no record
    old.write_text('{"scene": "chess", "frames": 1}\n')
    assert read_record(tmp_path) == {} and not is_recorded(old)
    with pytest.raises(
        HglocError, match=f"{old}: exists and is not .* from before that record has none"
    ):
        check_owned([old])
    (tmp_path / RECORD_NAME).write_text('{"version": 1, "files": {"../x": {}}}')
    with pytest.raises(HglocError, match=f"{RECORD_NAME}: is not a valid record"):
        is_recorded(old)
    (tmp_path / RECORD_NAME).write_text("[1]")
    with pytest.raises(HglocError, match="remove it"):
        check_owned([old])


def test_remove_recorded_removes_only_hgloc_files(tmp_path):
    mine = [tmp_path / f"view-{i:04d}.png" for i in range(3)]
    for p in mine:
        p.write_bytes(p.name.encode())
    record_outputs(mine)
    mine[2].write_bytes(b"edited")  # no longer hgloc's
    user = tmp_path / "view-0003.png"
    user.write_bytes(b"user")
    assert remove_recorded([*mine, user]) == mine[:2]
    assert not mine[0].exists() and mine[2].exists() and user.exists()
    assert set(read_record(tmp_path)) == {"view-0002.png"}


def test_concurrent_recorders_lose_no_entry(tmp_path):
    code = (
        "import sys; from pathlib import Path; from hgloc.core.ownership import write_recorded\n"
        "for i in range(15):\n"
        "    p = Path(sys.argv[1]) / f'{sys.argv[2]}-{i}.txt'\n"
        "    write_recorded(p, lambda t: t.write_text(str(i)))\n"
    )
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path), w]) for w in "ab"]
    assert [p.wait() for p in procs] == [0, 0]
    assert len(read_record(tmp_path)) == 30
