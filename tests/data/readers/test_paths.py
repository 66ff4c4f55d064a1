"""No name from a dataset reaches a file outside its root; scene names are single folder
names; data that cannot be right is an error naming the file and line (docs/security.md)."""

from __future__ import annotations

import random
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from hgloc.core.errors import DataError
from hgloc.data.readers import cambridge, sevenscenes
from hgloc.data.readers.access import check_scene_name, image_name_problem
from hgloc.data.readers.base import Problems
from hgloc.data.readers.cambridge import format_dataset, parse_dataset
from hgloc.data.readers.formats import open_sources
from hgloc.data.readers.imagelist import select_test
from hgloc.data.readers.poselist import open_pose_list
from hgloc.data.readers.registry import Selection
from hgloc.data.readers.sevenscenes.layout import format_pose
from tests.data.scene_tree import png_bytes

SECRET = b"SECRET-BYTES-OUTSIDE-THE-ROOT"
GOOD = ["db/a.png", "db/b.png", "query/c.png"]
# Names that try to step outside their root: drawn at random below.
PATTERNS = [
    "../../outside/secret.png",
    "../../../../../../outside/secret.png",
    "db/../../../outside/secret.png",
    "a/../../b/../../outside/secret.png",
    "..\\..\\outside\\secret.png",
    "ABSOLUTE",  # the secret's absolute path
    "/etc/passwd",
    "",
    ".",
    "..",
    "db//a.png",
    "./db/a.png",
    "evil.png",  # a symlink to the secret
    "evildir/secret.png",  # a folder symlink out of the root
    "db/../evil.png",
]
_OPENED: list[str] = []
_WATCH: set[str] = set()


def _audit(event, args):
    if event == "open" and _WATCH and isinstance(args[0], (str, bytes, Path)):
        path = args[0].decode() if isinstance(args[0], bytes) else str(args[0])
        if any(path.endswith(w) or Path(path).name == "secret.png" for w in _WATCH):
            _OPENED.append(path)


sys.addaudithook(_audit)


def _png(i: int) -> bytes:
    return png_bytes(np.random.default_rng(i).integers(0, 256, (8, 8, 3), np.uint8))


def _layout(base: Path, root: Path) -> Path:
    """Write the secret at base/outside and the good images plus the symlinks under root."""
    (base / "outside").mkdir(parents=True)
    secret = base / "outside" / "secret.png"
    secret.write_bytes(SECRET)
    for i, name in enumerate(GOOD):
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_bytes(_png(i))
    (root / "evil.png").symlink_to(secret)
    (root / "evildir").symlink_to(base / "outside", target_is_directory=True)
    return secret


def _poses_scene(base: Path, bad: str):
    root = base / "scene" / "images"
    _layout(base, root)
    lines = [f"{n} 1 0 0 0 {i} 0 0" for i, n in enumerate(GOOD)] + [f"{bad} 1 0 0 0 9 0 0"]
    (base / "scene" / "poses.txt").write_text("\n".join(lines) + "\n")
    where = f"poses.txt:{len(lines)}"
    return lambda: open_pose_list(
        base / "scene" / "poses.txt", root, split={"test_glob": "query/*"}
    ), where


def _colmap_scene(base: Path, bad: str):
    from hgloc.data.readers.colmap import open_model, write_model

    root = base / "proj" / "images"
    _layout(base, root)
    names = [*GOOD, bad]
    q = np.tile([1.0, 0, 0, 0], (len(names), 1))
    t = np.arange(len(names) * 3, dtype=float).reshape(-1, 3)
    write_model(base / "proj" / "sparse" / "0", names, q, t, np.eye(3), (8, 8), binary=False)
    where = "images.txt:"
    return lambda: open_model(base / "proj", split={"test_glob": "query/*"}), where


def _cambridge_scene(base: Path, bad: str):
    root = base / "src" / "Scene"
    _layout(base, root)
    rows = [(n, (i, 0, 0), (1, 0, 0, 0)) for i, n in enumerate(GOOD[:2])]
    text = format_dataset([*rows, (bad, (5, 0, 0), (1, 0, 0, 0))])
    (root / "dataset_train.txt").write_text(text)
    (root / "dataset_test.txt").write_text(format_dataset([(GOOD[2], (0, 0, 1), (1, 0, 0, 0))]))
    return lambda: cambridge.open_scene(base / "src", "Scene"), "dataset_train.txt:6"


READERS = {"poses": _poses_scene, "colmap": _colmap_scene, "cambridge": _cambridge_scene}


def test_random_traversal_names_never_reach_a_file_outside_the_root(tmp_path):
    pytest.importorskip("pycolmap")
    rng = random.Random(20240611)
    for draw in range(50):
        reader, pattern = rng.choice(sorted(READERS)), rng.choice(PATTERNS)
        base = tmp_path / f"d{draw}"
        bad = str(base / "outside" / "secret.png") if pattern == "ABSOLUTE" else pattern
        if reader == "colmap" and bad == "":
            bad = "."  # pycolmap cannot write an empty name
        opener, where = READERS[reader](base, bad)
        _OPENED.clear()
        _WATCH.add("outside/secret.png")
        try:
            for on_error in ("fail", "skip"):
                try:
                    src = opener()
                except DataError as err:  # refused when the table is read: file and line
                    assert where in str(err), (reader, bad, str(err))
                    continue
                with src:
                    try:
                        listed = [
                            r
                            for split in ("train", "test")
                            for r in src.list_split(split, Problems(on_error)).records
                        ]
                    except DataError as err:
                        assert on_error == "fail" and where in str(err), (reader, bad, str(err))
                        msg = str(err)
                        shown = (bad, repr(bad)[1:-1], bad.replace("\\", "/"))
                        assert any(v in msg for v in shown) or bad in (".", ""), (bad, msg)
                        continue
                    names = {r.color for r in listed}
                    assert bad not in names or image_name_problem(bad) is None
                    for rec in listed:
                        data = src.read_color(rec)
                        assert SECRET not in data, (reader, bad)
        finally:
            _WATCH.clear()
        assert not _OPENED, (reader, bad, _OPENED)


def test_pose_list_escape_names_file_line_and_name(tmp_path):
    opener, _ = _poses_scene(tmp_path, "../../outside/secret.png")
    with pytest.raises(DataError) as err:
        opener()
    msg = str(err.value)
    assert f"{tmp_path / 'scene' / 'poses.txt'}:4: image name '../../outside/secret.png'" in msg
    assert "inside the image folder" in msg


def test_symlink_out_of_the_root_is_refused_on_listing(tmp_path):
    opener, _ = _poses_scene(tmp_path, "evil.png")
    with opener() as src, pytest.raises(DataError) as err:
        src.list_split("train", Problems("fail"))
    assert "poses.txt:4: image 'evil.png' resolves to" in str(err.value)
    assert "outside the image folder" in str(err.value)
    problems = Problems("skip")
    with opener() as src:
        recs = src.list_split("train", problems).records
    assert [r.color for r in recs] == GOOD[:2]
    [entry] = problems.entries
    assert entry["file"].endswith("poses.txt:4") and "evil.png" in entry["reason"]


@pytest.mark.parametrize("bad", ["", ".", "..", "../x", "/abs", "a/b", "a\\b", "x\0"])
def test_scene_names_are_single_folder_names(tmp_path, bad):
    with pytest.raises(DataError, match="not a single folder name"):
        check_scene_name(bad, "--scenes")
    with pytest.raises(DataError, match="--scenes .* not a single folder name"):
        open_sources("7scenes", Selection(root=tmp_path, scenes=(bad,)), None)
    if bad:
        with pytest.raises(DataError, match="not a single folder name"):
            sevenscenes.open_scene(tmp_path, bad)
        with pytest.raises(DataError, match="not a single folder name"):
            cambridge.open_scene(tmp_path, bad)


def test_archive_named_dotdot_zip_is_refused(tmp_path):
    with zipfile.ZipFile(tmp_path / "...zip", "w") as z:
        z.writestr("../dataset_train.txt", format_dataset([]))
        z.writestr("dataset_train.txt", format_dataset([]))
    with pytest.raises(DataError, match=r"archive .*\.\.\.zip: scene name '\.\.' is not a single"):
        cambridge.find_scenes(tmp_path)


def test_root_given_as_dotdot_is_named_by_its_real_folder(tmp_path, monkeypatch):
    scene = tmp_path / "Scene"
    (scene / "sub").mkdir(parents=True)
    (scene / "dataset_train.txt").write_text(format_dataset([]))
    monkeypatch.chdir(scene / "sub")
    assert cambridge.find_scenes(Path("..")) == ["Scene"]


def test_pose_list_in_the_filesystem_root_needs_a_scene_name(tmp_path):
    with pytest.raises(DataError, match="not a single folder name"):
        open_pose_list(Path("/poses.txt"), tmp_path, split={"test_glob": "*"})


# -- Cambridge: the header is its exact lines, every other line a row -----------------------

HEAD = "Visual Landmark Dataset V1\nImageFile, Camera Position [X Y Z W P Q R]\n\n"


@pytest.mark.parametrize(
    "first_row",
    [
        "seq1/frame00001.pn 1 2 3 1 0 0 0",  # a typo in the suffix
        "seq1/frame00001.png, 1 2 3 1 0 0 0",  # a comma
        "ImageFile Camera Position [X Y Z W P Q R]",  # a header line that is not the real one
    ],
)
def test_cambridge_first_row_typo_is_not_taken_for_a_header(first_row):
    text = "\ufeff" + HEAD + first_row + "\nseq1/frame00002.png 1 2 3 1 0 0 0\n"
    rows, problems = parse_dataset(text, "D/dataset_train.txt")
    assert [r.name for r in rows] == ["seq1/frame00002.png"]
    [(err, file)] = problems
    assert (
        str(err).startswith("D/dataset_train.txt:4: not a data line")
        and file == "dataset_train.txt:4"
    )
    assert first_row in str(err)


def test_cambridge_exact_header_and_no_header_read_the_same():
    body = "seq1/frame00001.png 1 2 3 1 0 0 0\n"
    with_head, p1 = parse_dataset("\ufeff" + HEAD.replace("\n", "\r\n") + body, "D")
    without, p2 = parse_dataset(body, "D")
    assert not p1 and not p2 and [r.qt for r in with_head] == [r.qt for r in without]


# -- COLMAP: quaternions that cannot be right, names listed twice -----------------------------


def _text_model(tmp_path: Path, frames: bool = True) -> Path:
    from hgloc.data.readers.colmap import write_model

    model = tmp_path / "proj" / "sparse" / "0"
    q = np.tile([1.0, 0, 0, 0], (3, 1))
    write_model(model, GOOD, q, np.ones((3, 3)), np.eye(3), (8, 8), binary=False)
    if not frames:
        (model / "frames.txt").unlink()
        (model / "rigs.txt").unlink()
    for i, name in enumerate(GOOD):
        (tmp_path / "proj" / "images" / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / "proj" / "images" / name).write_bytes(_png(i))
    return model


def _edit_first_pose(path: Path, values: list[str], start: int) -> int:
    lines = path.read_text().split("\n")
    n = next(i for i, ln in enumerate(lines) if ln and not ln.startswith("#"))
    fields = lines[n].split()
    fields[start : start + 4] = values
    lines[n] = " ".join(fields)
    path.write_text("\n".join(lines))
    return n + 1


@pytest.mark.parametrize(
    "quat", [["0", "0", "0", "0"], ["2", "0", "0", "0"], ["0.5", "0.5", "0", "0"]]
)
@pytest.mark.parametrize("frames", [True, False], ids=["frames", "images_only"])
def test_colmap_zero_or_non_unit_quaternion_names_file_and_line(tmp_path, quat, frames):
    pytest.importorskip("pycolmap")
    from hgloc.data.readers.colmap import open_model

    model = _text_model(tmp_path, frames)
    target = model / ("frames.txt" if frames else "images.txt")
    line = _edit_first_pose(target, quat, 2 if frames else 1)
    before = target.read_bytes()
    with pytest.raises(DataError, match="not a rotation") as err:
        open_model(tmp_path / "proj", split={"test_glob": "query/*"})
    assert f"{target}:{line}" in str(err.value)
    assert target.read_bytes() == before


def test_colmap_duplicate_names_and_far_centres(tmp_path):
    pytest.importorskip("pycolmap")
    from hgloc.data.readers.colmap import open_model

    model = _text_model(tmp_path)
    text = (model / "images.txt").read_text()
    (model / "images.txt").write_text(text.replace("db/b.png", "db/a.png"))
    with pytest.raises(DataError, match=r"images.txt:7: image name 'db/a.png' is listed twice"):
        open_model(tmp_path / "proj", split={"test_glob": "query/*"})
    model = _text_model(tmp_path / "far")
    with pytest.raises(DataError, match=r"images.txt:\d+: translation .* not a plausible"):
        open_model(tmp_path / "far" / "proj", split={"test_glob": "query/*"}, scale=1e5)


def test_colmap_text_model_with_a_bom_reads_the_same(tmp_path):
    pytest.importorskip("pycolmap")
    from hgloc.data.readers.colmap import open_model, read_model

    model = _text_model(tmp_path)
    plain = read_model(model)
    for f in model.glob("*.txt"):
        f.write_bytes(b"\xef\xbb\xbf" + f.read_bytes())
    stored = {f: f.read_bytes() for f in model.iterdir()}
    names, q, t = read_model(model)
    assert names == plain[0] and np.array_equal(q, plain[1]) and np.array_equal(t, plain[2])
    assert {f: f.read_bytes() for f in model.iterdir()} == stored  # the input is untouched
    open_model(tmp_path / "proj", split={"test_glob": "query/*"}).close()


# -- pose lists and test lists ----------------------------------------------------------------


def test_pose_list_far_translation_and_bom(tmp_path):
    root = tmp_path / "scene" / "images"
    _layout(tmp_path, root)
    poses = tmp_path / "scene" / "poses.txt"
    poses.write_text("\ufeff" + "".join(f"{n} 1 0 0 0 {i} 0 0\n" for i, n in enumerate(GOOD)))
    test_list = tmp_path / "test.txt"
    test_list.write_text("\ufeffquery/c.png\n")
    with open_pose_list(poses, root, split={"test_list": test_list}) as src:
        assert [r.color for r in src.list_split("test", Problems()).records] == ["query/c.png"]
    poses.write_text(poses.read_text() + "far.png 1 0 0 0 0 20000.5 0\n")
    with pytest.raises(DataError, match=r"poses.txt:4: translation .* more than 10000 m"):
        open_pose_list(poses, root, split={"test_list": test_list})


def test_test_list_naming_a_frame_twice_names_both_lines(tmp_path):
    test_list = tmp_path / "test.txt"
    test_list.write_text("query/c.png\n\n# a comment\nquery/c.png\n")
    with pytest.raises(
        DataError, match=r"test.txt:4: 'query/c.png' is listed twice \(first on line 1\)"
    ):
        select_test(GOOD, test_list)


# -- 7-Scenes -----------------------------------------------------------------------------------


def _seven(root: Path, train="sequence1\r\n", test="sequence2\r\n", t=(0.5, 0.0, 0.0)) -> Path:
    scene = root / "chess"
    for seq in (1, 2):
        d = scene / f"seq-{seq:02d}"
        d.mkdir(parents=True)
        (d / "frame-000000.color.png").write_bytes(_png(seq))
        T = np.eye(4)
        T[:3, 3] = t
        (d / "frame-000000.pose.txt").write_bytes(b"\xef\xbb\xbf" + format_pose(T).encode())
    (scene / "TrainSplit.txt").write_bytes(b"\xef\xbb\xbf" + train.encode())
    (scene / "TestSplit.txt").write_bytes(b"\xef\xbb\xbf" + test.encode())
    return root


def test_sevenscenes_bom_split_and_pose_files_are_read(tmp_path):
    src = sevenscenes.open_scene(_seven(tmp_path), "chess")
    rec = src.list_split("train", Problems()).records[0]
    q, t = src.camera_pose(rec)
    np.testing.assert_allclose(t, [0.5, 0, 0]) and np.testing.assert_allclose(q, [1, 0, 0, 0])


def test_sevenscenes_split_overlap_names_both_files(tmp_path):
    src = sevenscenes.open_scene(_seven(tmp_path, test="sequence2\r\nsequence1\r\n"), "chess")
    for split in ("train", "test"):
        with pytest.raises(DataError) as err:
            src.list_split(split, Problems("skip"))
        msg = str(err.value)
        assert "sequence(s) 1 listed in both" in msg
        assert str(tmp_path / "chess" / "TrainSplit.txt") in msg
        assert str(tmp_path / "chess" / "TestSplit.txt") in msg


def test_sevenscenes_far_pose_and_symlinked_frame(tmp_path):
    src = sevenscenes.open_scene(_seven(tmp_path, t=(0.0, 0.0, 2e4)), "chess")
    rec = src.list_split("train", Problems()).records[0]
    with pytest.raises(DataError, match=r"frame-000000.pose.txt: translation .* 10000 m"):
        src.camera_pose(rec)
    (tmp_path / "secret.png").write_bytes(SECRET)
    color = tmp_path / "chess" / "seq-01" / "frame-000000.color.png"
    color.unlink()
    color.symlink_to(tmp_path / "secret.png")
    with pytest.raises(DataError, match=r"frame-000000.color.png resolves to .*outside"):
        src.read_color(src.list_split("train", Problems()).records[0])


def test_image_name_rule():
    for ok in ("a.png", "seq1/frame00001.png", "a b.png", "x..png"):
        assert image_name_problem(ok) is None
    for bad in ("", ".", "..", "../a", "/a", "C:a", "a/../b", "a//b", "a\\..\\b", "a\0"):
        assert image_name_problem(bad) is not None, bad
