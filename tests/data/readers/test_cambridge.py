"""Cambridge Landmarks: the pose convention on hand-computed rows, tolerant and strict parsing,
archives read in place, detection."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from hgloc.core.errors import DataError
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.data.readers.cambridge import format_dataset, parse_dataset, to_pose
from hgloc.geometry import pose_to_matrix
from hgloc.synth.writer import group_files, write_tree
from tests.data.scene_tree import png_bytes, read_manifest, read_shard

OPTS = {"workers": 0, "image_size": 16, "progress": False}


S = math.sqrt(0.5)


# ShopFacade, seq1/frame00001.png of dataset_train.txt (vislearn/LessMore issue 2).
SHOP_Q = (0.712261, 0.682691, -0.123193, 0.106962)


SHOP_C = (-0.157816, -10.413150, 1.832074)


TRAIN = [
    ("seq1/frame00001.png", SHOP_C, SHOP_Q),
    # Centre (1, 2, 3), world-to-camera rotation 90 degrees about z.
    ("seq1/frame00002.png", (1.0, 2.0, 3.0), (S, 0.0, 0.0, S)),
    ("seq2/frame00007.png", (-4.0, 0.5, 2.0), (1.0, 0.0, 0.0, 0.0)),
]


TEST = [("seq3/frame00000.png", (0.0, 0.0, 1.5), (0.0, 1.0, 0.0, 0.0))]


def _image(i: int) -> bytes:
    rng = np.random.default_rng(i)
    return png_bytes(rng.integers(0, 256, size=(24, 32, 3), dtype=np.uint8))


def scene_files(train=TRAIN, test=TEST, **fmt) -> dict[str, bytes]:
    files = {name: _image(i) for i, (name, _, _) in enumerate(train + test)}
    files["dataset_train.txt"] = format_dataset(train, **fmt).encode()
    files["dataset_test.txt"] = format_dataset(test, **fmt).encode()
    return files


def write_scene(root: Path, files: dict, name: str = "ShopFacade", zipped: bool = False) -> Path:
    target = root / (f"{name}.zip" if zipped else name)
    write_tree(target, group_files(files), "zip" if zipped else "folder")
    return root


BAD = {
    "bad_line": ("seq1/frame00009.png 1.0 2.0 3.0 0.5\n", "expected 8 values"),
    "not_a_number": ("seq1/frame00009.png 1.0 2.0 x 1 0 0 0\n", "Z is not a number"),
    "non_unit": ("seq1/frame00009.png 1.0 2.0 3.0 0.9 0.0 0.0 0.0\n", "norm 0.9, not 1"),
    "far_away": (
        "seq5/frame00297.png 3117382476.41 -137672612.29 -1240777531.79 0.308042 -0.508641 "
        "0.232939 0.769503\n",
        "not a plausible position",
    ),
    "text_after_data": ("this is not a row\n", "not a data line"),
    "twice": (format_dataset(TRAIN[:1]).splitlines()[-1] + "\n", "listed twice"),
}


def test_hand_computed_poses_are_the_conjugate_rotation_and_the_centre(tmp_path):
    root = write_scene(tmp_path / "src", scene_files())
    (m,) = prepare(PrepareConfig(root=root, out=tmp_path / "out", **OPTS))  # format detected
    assert (
        read_manifest(m.parent)["dataset"] == "cambridge"
        and read_manifest(m.parent)["units"] == "m"
    )
    got = read_shard(m.parent, "train")
    assert got["seq"].tolist() == [1, 1, 2] and got["frame"].tolist() == [1, 2, 7]
    # 90 degrees about z world-to-camera: camera-to-world is -90 degrees about z.
    np.testing.assert_allclose(got["q"][1], [S, 0, 0, -S], atol=1e-6)
    np.testing.assert_allclose(got["t"][1], [1, 2, 3], atol=1e-6)
    np.testing.assert_allclose(got["q"][2], [1, 0, 0, 0], atol=1e-6)
    # ShopFacade: the camera-to-world rotation is R(q)^T, so the camera's y axis (image
    # down) points down in the world (-z): an upright camera (the matrix of the issue).
    T = pose_to_matrix(
        torch.from_numpy(got["q"][0]).double(), torch.from_numpy(got["t"][0]).double()
    )
    np.testing.assert_allclose(T[:3, 1], [-0.015836, 0.044984, -0.998862], atol=1e-5)
    np.testing.assert_allclose(T[:3, 3], SHOP_C, atol=1e-5)
    assert (got["q"][:, 0] >= 0).all()
    test = read_shard(m.parent, "test")
    # 180 degrees about x is its own inverse; with w = 0 the sign is free.
    np.testing.assert_allclose(np.abs(test["q"][0]), [0, 1, 0, 0], atol=1e-6)
    m = read_manifest(m.parent)
    assert m["splits"]["test"]["names"] == ["seq3/frame00000.png"]
    assert m["splits"]["train"]["sequences"] == [1, 2] and m["source"]["layout"] == "folder"
    assert m["default_beta"] > 0


def test_to_pose_by_hand():
    qt = to_pose((1, 2, 3), (S, 0, 0, S))
    np.testing.assert_allclose(qt, [S, 0, 0, -S, 1, 2, 3], atol=1e-12)
    qt = to_pose((0, 0, 0), (-S, 0, 0, S))  # sign not normalised in the files
    np.testing.assert_allclose(qt[:4], [S, 0, 0, S], atol=1e-12)


def test_crlf_bom_extra_headers_and_blank_lines_read_the_same(tmp_path):
    plain = prepare(
        PrepareConfig(root=write_scene(tmp_path / "a", scene_files()), out=tmp_path / "oa", **OPTS)
    )[0]
    files = scene_files(newline="\r\n")
    text = files["dataset_train.txt"].decode()
    head, _, body = text.partition("\r\n\r\n")
    files["dataset_train.txt"] = (
        "\ufeff" + head + "\r\n\r\n\r\n" + body.replace("\r\n", "\r\n\r\n")
    ).encode()
    files["dataset_test.txt"] = b"\n".join(files["dataset_test.txt"].splitlines()[3:])  # no header
    odd = prepare(
        PrepareConfig(root=write_scene(tmp_path / "b", files), out=tmp_path / "ob", **OPTS)
    )[0]
    for split in ("train", "test"):
        a, b = read_shard(plain.parent, split), read_shard(odd.parent, split)
        for key in ("images", "q", "t", "seq", "frame"):
            np.testing.assert_array_equal(a[key], b[key])


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_row_fails_naming_the_line_or_is_skipped(case, tmp_path):
    line, problem = BAD[case]
    files = scene_files()
    files["dataset_train.txt"] += line.encode()
    root = write_scene(tmp_path / "src", files)
    with pytest.raises(DataError) as err:
        prepare(PrepareConfig(root=root, out=tmp_path / "out", **OPTS))
    assert "dataset_train.txt:7: " in str(err.value) and problem in str(err.value)
    assert not (tmp_path / "out" / "ShopFacade" / "manifest.json").exists()
    prepare(PrepareConfig(root=root, out=tmp_path / "out", on_error="skip", **OPTS))
    m = read_manifest(tmp_path / "out" / "ShopFacade")
    assert m["splits"]["train"]["frames"] == len(TRAIN)
    [entry] = m["skipped"]
    assert entry["file"] == "dataset_train.txt:7" and entry["seq"] is None
    assert problem in entry["reason"] and entry["split"] == "train"


def test_missing_image_fails_or_is_skipped(tmp_path):
    files = scene_files()
    del files["seq1/frame00002.png"]
    root = write_scene(tmp_path / "src", files)
    with pytest.raises(DataError, match=r"missing file .*ShopFacade/seq1/frame00002\.png"):
        prepare(PrepareConfig(root=root, out=tmp_path / "out", **OPTS))
    prepare(PrepareConfig(root=root, out=tmp_path / "out", on_error="skip", **OPTS))
    m = read_manifest(tmp_path / "out" / "ShopFacade")
    [entry] = m["skipped"]
    assert (entry["seq"], entry["frame"], entry["file"]) == (1, 2, "seq1/frame00002.png")
    assert m["splits"]["train"]["frames"] == 2
    assert m["splits"]["train"]["names"] == ["seq1/frame00001.png", "seq2/frame00007.png"]


def test_missing_split_file_always_fails(tmp_path):
    files = scene_files()
    del files["dataset_test.txt"]
    root = write_scene(tmp_path / "src", files)
    for on_error in ("fail", "skip"):
        with pytest.raises(DataError, match="missing split file .*dataset_test.txt"):
            prepare(PrepareConfig(root=root, out=tmp_path / "out", on_error=on_error, **OPTS))


def test_official_archive_read_in_place_gives_the_same_shards(tmp_path):
    folder = prepare(
        PrepareConfig(root=write_scene(tmp_path / "a", scene_files()), out=tmp_path / "oa", **OPTS)
    )[0]
    root = write_scene(tmp_path / "b", scene_files(), zipped=True)
    assert sorted(p.name for p in root.iterdir()) == ["ShopFacade.zip"]
    (zipped,) = prepare(PrepareConfig(root=root, out=tmp_path / "ob", **OPTS))
    for split in ("train", "test"):
        a, b = read_shard(folder.parent, split), read_shard(zipped.parent, split)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    m = read_manifest(zipped.parent)
    assert m["source"]["layout"] == "zip" and m["source"]["path"].endswith("ShopFacade.zip")
    files = scene_files()
    del files["seq1/frame00001.png"]
    broken = write_scene(tmp_path / "c", files, zipped=True)
    with pytest.raises(
        DataError, match=r"missing file .*ShopFacade\.zip:ShopFacade/seq1/frame00001"
    ):
        prepare(PrepareConfig(root=broken, out=tmp_path / "oc", **OPTS))


def test_detection_and_ambiguity(tmp_path, chess_files):
    from tests.data.scene_tree import write_folder

    root = write_scene(tmp_path / "src", scene_files())
    write_scene(root, scene_files(), name="KingsCollege", zipped=True)
    out = prepare(PrepareConfig(root=root, out=tmp_path / "out", **OPTS))
    assert [p.parent.name for p in out] == ["KingsCollege", "ShopFacade"]
    write_folder(root, "chess", chess_files[0])
    with pytest.raises(DataError) as err:
        prepare(PrepareConfig(root=root, out=tmp_path / "o2", **OPTS))
    msg = str(err.value)
    assert "more than one kind of dataset" in msg and "--format 7scenes|cambridge" in msg
    assert "chess" in msg and "ShopFacade" in msg
    (m,) = prepare(PrepareConfig(root=root, out=tmp_path / "o3", format="7scenes", **OPTS))
    assert read_manifest(m.parent)["dataset"] == "7scenes"
    with pytest.raises(ValueError, match="--depth does not apply to --format cambridge"):
        prepare(
            PrepareConfig(root=root, out=tmp_path / "o4", format="cambridge", depth=True, **OPTS)
        )
    with pytest.raises(ValueError, match="--test-glob does not apply"):
        prepare(
            PrepareConfig(
                root=root, out=tmp_path / "o4", format="cambridge", test_glob="seq3/*", **OPTS
            )
        )


def test_parse_dataset_names_file_and_line():
    rows, problems = parse_dataset("Visual Landmark Dataset V1\n\nx.png 1 2 3 1 0 0 0\nfoo\n", "D")
    assert [r.name for r in rows] == ["x.png"] and rows[0].where == "D:3"
    [(err, file)] = problems
    assert str(err).startswith("D:4: not a data line") and str(err).endswith(": 'foo'")
    assert file == "D:4"


def test_workers_and_reruns(tmp_path):
    root = write_scene(tmp_path / "src", scene_files(), zipped=True)
    (one,) = prepare(PrepareConfig(root=root, out=tmp_path / "o1", **OPTS))
    (two,) = prepare(PrepareConfig(root=root, out=tmp_path / "o2", **{**OPTS, "workers": 2}))
    for split in ("train", "test"):
        a, b = read_shard(one.parent, split), read_shard(two.parent, split)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    # A changed pose in dataset_test.txt rebuilds the test shard only (poses are inputs).
    folder = write_scene(tmp_path / "f", scene_files())
    (m,) = prepare(PrepareConfig(root=folder, out=tmp_path / "o3", **OPTS))
    before = {p.name: p.stat().st_mtime_ns for p in m.parent.iterdir()}
    prepare(PrepareConfig(root=folder, out=tmp_path / "o3", **OPTS))
    assert {p.name: p.stat().st_mtime_ns for p in m.parent.iterdir()} == before
    moved = [(TEST[0][0], (0.0, 0.0, 2.5), TEST[0][2])]
    (folder / "ShopFacade" / "dataset_test.txt").write_text(format_dataset(moved))
    prepare(PrepareConfig(root=folder, out=tmp_path / "o3", **OPTS))
    after = {p.name: p.stat().st_mtime_ns for p in m.parent.iterdir()}
    assert {k for k in after if after[k] != before[k]} == {"test-00000.h5", "manifest.json"}
    np.testing.assert_allclose(read_shard(m.parent, "test")["t"][0], [0, 0, 2.5])
