"""COLMAP models (through pycolmap) and plain pose lists: round trips from known poses,
--scale, the test split options, and the message without pycolmap."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hgloc.cli.main import main
from hgloc.core.errors import DataError, HglocError
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from hgloc.data.readers.posefile import write_poses
from hgloc.geometry import canonical_quaternion, quaternion_xyzw_to_wxyz
from tests.data.scene_tree import png_bytes, read_manifest, read_shard

OPTS = {"workers": 0, "image_size": 16, "progress": False}


NAMES = [
    "db/seq1/img_001.png",
    "db/seq1/img_002.png",
    "db/seq2/img_001.png",
    "query/img_a.png",
    "query/img_b.png",
]


K = np.array([[30.0, 0, 16], [0, 30, 12], [0, 0, 1]])


def known_poses(n: int = len(NAMES), seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Camera-to-world ``(q wxyz w >= 0, t)`` float64."""
    rot = Rotation.random(n, random_state=seed)
    q = canonical_quaternion(quaternion_xyzw_to_wxyz(rot.as_quat())).numpy()
    t = np.random.default_rng(seed).uniform(-5, 5, size=(n, 3))
    return q, t


def write_images(folder: Path, names=NAMES) -> Path:
    for i, name in enumerate(names):
        rng = np.random.default_rng(i)
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(png_bytes(rng.integers(0, 256, (24, 32, 3), np.uint8)))
    return folder


def colmap_project(root: Path, binary: bool = True) -> Path:
    from hgloc.data.readers.colmap import write_model

    q, t = known_poses()
    write_model(root / "sparse" / "0", NAMES, q, t, K, (24, 32), binary=binary)
    write_images(root / "images")
    (root / "test.txt").write_text("query/img_a.png\nquery/img_b.png\n")
    return root


def check_poses(out: Path, q: np.ndarray, t: np.ndarray, scale: float = 1.0) -> None:
    m = read_manifest(out)
    for split in ("train", "test"):
        got = read_shard(out, split)
        idx = [NAMES.index(n) for n in m["splits"][split]["names"]]
        dots = np.abs((got["q"].astype(np.float64) * q[idx]).sum(axis=1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-6)  # same rotation, up to sign
        np.testing.assert_allclose(got["t"], t[idx] * scale, atol=1e-5 * scale)


def pose_list(root: Path, scale_units: float = 1.0) -> Path:
    q, t = known_poses()
    records = [{"image": n, "q": q[i], "t": t[i] * scale_units} for i, n in enumerate(NAMES)]
    root.mkdir(parents=True)
    write_poses(root / "poses.txt", records)
    write_images(root / "images")
    return root


@pytest.mark.parametrize("binary", [True, False], ids=["bin", "txt"])
def test_model_written_by_pycolmap_round_trips_through_prepare(binary, tmp_path):
    pytest.importorskip("pycolmap")
    root = colmap_project(tmp_path / "proj", binary=binary)
    (m,) = prepare(
        PrepareConfig(root=root, out=tmp_path / "out", test_list=root / "test.txt", **OPTS)
    )  # detected
    assert m == tmp_path / "out" / "proj" / "manifest.json"
    man = read_manifest(m.parent)
    assert man["dataset"] == "colmap" and man["units"] == "model units"
    assert man["splits"]["test"]["names"] == ["query/img_a.png", "query/img_b.png"]
    assert man["splits"]["train"]["names"] == NAMES[:3]
    assert man["source"]["path"] == str((root / "sparse" / "0").resolve())
    assert man["source"]["images"] == str((root / "images").resolve())
    check_poses(m.parent, *known_poses())
    # db/seq1, db/seq2 -> sequences 1 and 2 (their digits); query/ -> its own sequence.
    assert read_shard(m.parent, "train")["seq"].tolist() == [1, 1, 2]


def test_old_text_model_without_rigs_and_frames(tmp_path):
    pytest.importorskip("pycolmap")
    root = colmap_project(tmp_path / "proj", binary=False)
    model = root / "sparse" / "0"
    for name in ("rigs.txt", "frames.txt"):
        (model / name).unlink(missing_ok=True)
    assert sorted(p.name for p in model.iterdir()) == ["cameras.txt", "images.txt", "points3D.txt"]
    (m,) = prepare(
        PrepareConfig(
            root=model, out=tmp_path / "out", format="colmap", test_glob="query/*", **OPTS
        )
    )
    assert m.parent.name == "proj"  # the project's name, from sparse/0
    check_poses(m.parent, *known_poses())


def test_scale_doubles_translations(tmp_path):
    pytest.importorskip("pycolmap")
    root = colmap_project(tmp_path / "proj")
    (m,) = prepare(
        PrepareConfig(root=root, out=tmp_path / "out", test_glob="query/*", scale=2.0, **OPTS)
    )
    assert read_manifest(m.parent)["units"] == "m"
    check_poses(m.parent, *known_poses(), scale=2.0)
    (m1,) = prepare(PrepareConfig(root=root, out=tmp_path / "out1", test_glob="query/*", **OPTS))
    np.testing.assert_allclose(
        read_shard(m.parent, "train")["t"], 2 * read_shard(m1.parent, "train")["t"], rtol=1e-6
    )
    np.testing.assert_array_equal(
        read_shard(m.parent, "train")["q"], read_shard(m1.parent, "train")["q"]
    )
    assert read_manifest(m.parent)["default_beta"] == pytest.approx(
        2 * read_manifest(m1.parent)["default_beta"], rel=0.06
    )  # beta scales with the units (two significant digits)
    with pytest.raises(ValueError, match="--scale must be a positive number"):
        prepare(
            PrepareConfig(root=root, out=tmp_path / "o2", test_glob="query/*", scale=-1.0, **OPTS)
        )


def test_test_split_must_be_given_and_valid(tmp_path):
    pytest.importorskip("pycolmap")
    root = colmap_project(tmp_path / "proj")
    with pytest.raises(DataError) as err:
        prepare(PrepareConfig(root=root, out=tmp_path / "out", **OPTS))
    assert "--test-list FILE" in str(err.value) and "leak" in str(err.value)
    with pytest.raises(DataError, match="not both"):
        prepare(
            PrepareConfig(
                root=root, out=tmp_path / "out", test_list=root / "test.txt", test_glob="q*", **OPTS
            )
        )
    (root / "bad.txt").write_text("query/img_a.png\nquery/nope.png\n")
    with pytest.raises(DataError, match="'query/nope.png' not among the 5 images"):
        prepare(PrepareConfig(root=root, out=tmp_path / "out", test_list=root / "bad.txt", **OPTS))
    with pytest.raises(DataError, match="chooses no image"):
        prepare(PrepareConfig(root=root, out=tmp_path / "out", test_glob="nothing/*", **OPTS))
    with pytest.raises(DataError, match="nothing is left to train on"):
        prepare(PrepareConfig(root=root, out=tmp_path / "out", test_glob="*", **OPTS))
    assert not (tmp_path / "out" / "proj").exists()


def test_missing_image_fails_or_is_skipped(tmp_path):
    pytest.importorskip("pycolmap")
    root = colmap_project(tmp_path / "proj")
    (root / "images" / NAMES[1]).unlink()
    with pytest.raises(DataError, match="missing file .*img_002.png"):
        prepare(PrepareConfig(root=root, out=tmp_path / "out", test_glob="query/*", **OPTS))
    (m,) = prepare(
        PrepareConfig(root=root, out=tmp_path / "out", test_glob="query/*", on_error="skip", **OPTS)
    )
    man = read_manifest(m.parent)
    assert [e["file"] for e in man["skipped"]] == [NAMES[1]]
    assert man["splits"]["train"]["names"] == [NAMES[0], NAMES[2]]


def test_without_pycolmap_the_message_says_what_to_install(tmp_path, monkeypatch, capsys):
    (tmp_path / "proj" / "sparse" / "0").mkdir(parents=True)
    for name in ("cameras.bin", "images.bin"):
        (tmp_path / "proj" / "sparse" / "0" / name).write_bytes(b"")
    monkeypatch.setitem(sys.modules, "pycolmap", None)  # import pycolmap -> ImportError
    with pytest.raises(HglocError, match=r'pip install "hgloc\[colmap\]"'):
        prepare(PrepareConfig(root=tmp_path / "proj", out=tmp_path / "out", test_glob="q*", **OPTS))
    args = [
        "prepare",
        "--root",
        str(tmp_path / "proj"),
        "--out",
        str(tmp_path / "out"),
        "--test-glob",
        "q*",
        "--no-progress",
    ]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "--format colmap reads and writes COLMAP models with pycolmap" in err
    assert 'pip install "hgloc[colmap]"' in err
    from hgloc.synth import synth_scene

    with pytest.raises(HglocError, match="hgloc synth --layout colmap .*pip install"):
        synth_scene(tmp_path / "s", layout="colmap", frames=1, image_size=(8, 8), progress=False)
    assert not (tmp_path / "s").exists()  # nothing rendered


def test_pose_list_round_trips_and_scales(tmp_path):
    root = pose_list(tmp_path / "myroom")
    (m,) = prepare(
        PrepareConfig(
            root=None,
            out=tmp_path / "out",
            poses=root / "poses.txt",
            images=root / "images",
            test_glob="query/*",
            **OPTS,
        )
    )
    assert m.parent.name == "myroom"  # the pose file's folder
    man = read_manifest(m.parent)
    assert man["dataset"] == "poses" and man["units"] == "m"
    check_poses(m.parent, *known_poses())
    (m2,) = prepare(
        PrepareConfig(
            root=root, out=tmp_path / "o2", test_glob="query/*", scale=2.0, scenes=["other"], **OPTS
        )
    )  # format detected from poses.txt beside images/
    assert m2.parent.name == "other" and read_manifest(m2.parent)["dataset"] == "poses"
    check_poses(m2.parent, *known_poses(), scale=2.0)
    with pytest.raises(DataError, match="leak"):
        prepare(PrepareConfig(root=root, out=tmp_path / "o3", **OPTS))
    with pytest.raises(ValueError, match="--depth does not apply to --format poses"):
        prepare(
            PrepareConfig(root=root, out=tmp_path / "o3", depth=True, test_glob="query/*", **OPTS)
        )


def test_pose_list_errors_name_the_line(tmp_path):
    root = pose_list(tmp_path / "myroom")
    lines = (root / "poses.txt").read_text().splitlines()
    lines[2] = lines[2].replace(lines[2].split()[1], "0.5", 1)  # qw: not a unit quaternion
    (root / "poses.txt").write_text("\n".join(lines) + "\n")
    for on_error in ("fail", "skip"):  # the pose list is read strictly
        with pytest.raises(DataError, match=r"poses.txt:3: quaternion norm"):
            prepare(
                PrepareConfig(
                    root=root, out=tmp_path / "out", test_glob="query/*", on_error=on_error, **OPTS
                )
            )
