"""Tests of hgloc.data.readers.synthmark: a scene hgloc synth wrote is known by its marker."""

from __future__ import annotations

import zipfile

from hgloc.data.readers.synthmark import SYNTH_MARKER, SYNTH_ZIP_COMMENT, is_synthetic
from hgloc.synth import writer


def test_is_synthetic_reads_synths_marker_or_archive_comment(tmp_path):
    assert (writer.MARKER, writer.ZIP_COMMENT) == (SYNTH_MARKER, SYNTH_ZIP_COMMENT)
    files = [("", [("a.txt", b"a")])]
    folder = writer.write_tree(tmp_path / "room", files)
    archive = writer.write_tree(tmp_path / "room.zip", files, "zip")
    assert is_synthetic(folder) and is_synthetic(archive)
    (folder / SYNTH_MARKER).unlink()
    with zipfile.ZipFile(archive, "a") as z:
        z.comment = b"a real download"
    (tmp_path / "broken.zip").write_bytes(b"not a zip")
    for path in (folder, archive, tmp_path / "broken.zip", tmp_path / "missing"):
        assert not is_synthetic(path), path
