"""The run folder: refusing to clobber a run, removing one, metrics.jsonl, the epoch line."""

from __future__ import annotations

import json
import types

import pytest

from hgloc.core.errors import HglocError
from hgloc.training.runfolder import (
    END_OF_SCHEDULE,
    RUN_FILES,
    check_out,
    epoch_line,
    log_scalars,
    read_metrics,
    remove_run,
)


def opts(resume=False, overwrite=False):
    return types.SimpleNamespace(resume=resume, overwrite=overwrite)


def test_constants():
    assert RUN_FILES == ("config.json", "metrics.jsonl", "last.pt", "final.pt", "best.pt", "tb")
    assert END_OF_SCHEDULE == "end of schedule"


def test_new_or_empty_folders_are_fine(tmp_path):
    check_out(tmp_path / "a" / "b", opts())
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "notes.txt").write_text("x")  # not a run file
    check_out(tmp_path / "empty", opts())


def test_a_file_is_not_a_folder(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(HglocError, match=r"^--out .*f: exists and is not a folder$"):
        check_out(tmp_path / "f", opts())
    with pytest.raises(HglocError, match=r"^--out .*f/run: .*f is a file, not a folder$"):
        check_out(tmp_path / "f" / "run", opts())


def test_an_existing_run_needs_resume_or_overwrite(tmp_path):
    (tmp_path / "config.json").write_text("{}")
    (tmp_path / "tb").mkdir()
    with pytest.raises(
        HglocError,
        match=r"already holds a run \(config.json, tb\): pass "
        "--resume to continue it or --overwrite to replace it",
    ):
        check_out(tmp_path, opts())
    check_out(tmp_path, opts(resume=True))
    check_out(tmp_path, opts(overwrite=True))


def test_remove_run_removes_only_run_files(tmp_path):
    for name in ("config.json", "last.pt", "keep.txt"):
        (tmp_path / name).write_text("x")
    (tmp_path / "tb").mkdir()
    (tmp_path / "tb" / "events").write_text("x")
    remove_run(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]
    remove_run(tmp_path)  # nothing left to remove: fine


def test_log_scalars():
    seen = []
    writer = types.SimpleNamespace(add_scalar=lambda k, v, e: seen.append((k, v, e)))
    record = {"epoch": 2, "loss": 0.5, "note": "x", "val": {"score": 1.0}, "test": {"t": 3}}
    log_scalars(writer, record, 2)
    assert sorted(seen) == [
        ("epoch", 2, 2),
        ("loss", 0.5, 2),
        ("test/t", 3, 2),
        ("val/score", 1.0, 2),
    ]


def test_read_metrics(tmp_path):
    path = tmp_path / "metrics.jsonl"
    assert read_metrics(path, 5) == []
    lines = [json.dumps({"epoch": e, "loss": 1.0}) for e in (1, 2, 3)]
    path.write_text("\n".join([*lines, '{"epoch": 4, "lo', '{"no": 1}', "[]"]) + "\n")
    assert read_metrics(path, 2) == lines[:2]
    assert read_metrics(path, 10) == lines


RECORD = {
    "epoch": 3,
    "loss": 0.12345,
    "loss_t": 0.1,
    "loss_q": 0.02345,
    "lr": 1e-4,
    "images_per_s": 123.6,
}


def test_epoch_line():
    assert epoch_line(RECORD, 10) == (
        "epoch 3/10  loss 0.1235 (t 0.1000, q 0.0234)  lr 1e-04  124 img/s"
    )


def test_epoch_line_with_val_and_test():
    v = {"median_translation_m": 0.234, "median_rotation_deg": 9.531, "score": 1.25}
    t = {"median_translation_m": 0.5, "median_rotation_deg": 10.0}
    line = epoch_line({**RECORD, "val": v, "test": t}, 10)
    assert line.endswith("img/s  val 0.23m, 9.53° (score 1.250)  test 0.50m, 10.00°")
