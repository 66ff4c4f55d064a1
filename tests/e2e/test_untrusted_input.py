"""hgloc prepare and localize's decoder on hostile input: names escaping their root, scene
names escaping --out, an image header claiming 10^10 pixels (docs/security.md). Each refusal
is a DataError (exit code 1) naming the file, and the input files are left byte-identical."""

from __future__ import annotations

import hashlib
import json
import shutil
import struct
import zlib
from pathlib import Path

import h5py
import numpy as np
import pytest

from hgloc.cli.main import main
from hgloc.core.errors import DataError
from hgloc.data.images import MAX_PIXELS, decode_color, decode_depth, header_size, read_image
from hgloc.data.prepare.config import PrepareConfig
from hgloc.data.prepare.pipeline import prepare
from tests.data.scene_tree import png_bytes
from tests.helpers import train_cli

OPTS = {"workers": 0, "image_size": 16, "progress": False}
NAMES = ["db/a.png", "db/b.png", "query/c.png"]


def _run(**kw):
    return prepare(PrepareConfig(**{**OPTS, **kw}))


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def bomb_png(width: int = 100_000, height: int = 100_000) -> bytes:
    """A valid-looking PNG of a few dozen bytes whose IHDR (valid CRC) claims width x height."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)  # 8-bit RGB
    idat = zlib.compress(b"\0" * 64)
    return (
        b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")
    )


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and not p.is_symlink()
    }


def _pose_list(base: Path, extra: str | None = None, images: dict | None = None) -> Path:
    root = base / "room"
    for i, name in enumerate(NAMES):
        (root / "images" / name).parent.mkdir(parents=True, exist_ok=True)
        rng = np.random.default_rng(i)
        (root / "images" / name).write_bytes(png_bytes(rng.integers(0, 256, (24, 32, 3), np.uint8)))
    for name, data in (images or {}).items():
        (root / "images" / name).write_bytes(data)
    lines = [f"{n} 1 0 0 0 {i} 0 0" for i, n in enumerate(NAMES + list(images or {}))]
    if extra is not None:
        lines.append(f"{extra} 1 0 0 0 0 0 1")
    (root / "poses.txt").write_text("\n".join(lines) + "\n")
    return root


def test_bomb_png_header_is_what_the_test_claims():
    data = bomb_png()
    assert len(data) < 400 and header_size(data) == (100_000, 100_000)
    assert 100_000 * 100_000 > MAX_PIXELS == 50_000_000


def test_decoders_refuse_a_header_claiming_too_many_pixels_before_decoding(tmp_path):
    for decode in (decode_color, decode_depth):
        with pytest.raises(DataError) as err:
            decode(bomb_png(), "room/images/huge.png")
        assert str(err.value).startswith(
            "room/images/huge.png: the image header claims 100000x100000"
        )
        assert err.value.exit_code == 1
    path = tmp_path / "huge.png"
    path.write_bytes(bomb_png())
    with pytest.raises(DataError, match=r"^the image header claims 100000x100000 pixels"):
        read_image(path)  # localize's reader; localize prefixes the path
    assert path.read_bytes() == bomb_png()
    small = png_bytes(np.zeros((4, 6, 3), np.uint8))
    assert header_size(small) == (6, 4) and tuple(decode_color(small).shape) == (3, 4, 6)


def test_prepare_refuses_an_image_bomb_by_name(tmp_path):
    root = _pose_list(tmp_path, images={"db/huge.png": bomb_png()})
    before = _digest(tmp_path)
    with pytest.raises(DataError) as err:
        _run(root=root, out=tmp_path / "out", test_glob="query/*")
    assert f"{root / 'images' / 'db' / 'huge.png'}: the image header claims" in str(err.value)
    assert not (tmp_path / "out" / "room" / "manifest.json").exists()
    (m,) = _run(root=root, out=tmp_path / "skip", test_glob="query/*", on_error="skip")
    assert "db/huge.png" in m.read_text() and "100000x100000" in m.read_text()
    assert _digest(tmp_path / "room") == {
        k[5:]: v for k, v in before.items() if k.startswith("room/")
    }


@pytest.mark.parametrize(
    "name", ["../../outside/secret.png", "ABS", "db/../../../outside/secret.png"]
)
def test_prepare_refuses_a_pose_list_name_outside_the_image_folder(tmp_path, name):
    (tmp_path / "outside").mkdir()
    secret = tmp_path / "outside" / "secret.png"
    secret.write_bytes(png_bytes(np.full((24, 32, 3), 7, np.uint8)))
    name = str(secret) if name == "ABS" else name
    root = _pose_list(tmp_path, extra=name)
    before = _digest(tmp_path)
    for on_error in ("fail", "skip"):  # the pose list is read strictly
        with pytest.raises(DataError) as err:
            _run(root=root, out=tmp_path / "out", test_glob="query/*", on_error=on_error)
        assert f"{root / 'poses.txt'}:4: image name {name!r}" in str(err.value)
        assert err.value.exit_code == 1
    assert not (tmp_path / "out" / "room").exists()
    assert _digest(tmp_path) == before


def test_prepare_skips_or_refuses_a_symlink_out_of_the_image_folder(tmp_path):
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "secret.png").write_bytes(png_bytes(np.full((24, 32, 3), 7, np.uint8)))
    root = _pose_list(tmp_path, extra="db/link.png")
    (root / "images" / "db" / "link.png").symlink_to(tmp_path / "outside" / "secret.png")
    before = _digest(tmp_path)
    with pytest.raises(DataError, match=r"poses.txt:4: image 'db/link.png' resolves to .*outside"):
        _run(root=root, out=tmp_path / "out", test_glob="query/*")
    (m,) = _run(root=root, out=tmp_path / "out", test_glob="query/*", on_error="skip")
    text = m.read_text()
    assert "db/link.png" in text and "resolves to" in text
    assert _digest(tmp_path / "room") == {
        k[5:]: v for k, v in before.items() if k.startswith("room/")
    }


@pytest.mark.parametrize("scene", ["../escaped", "/tmp/abs-scene", "..", "."])
def test_prepare_scene_name_cannot_leave_out(tmp_path, scene):
    root = _pose_list(tmp_path)
    out = tmp_path / "deep" / "out"
    out.mkdir(parents=True)
    before = sorted(p.name for p in tmp_path.rglob("*"))
    with pytest.raises(DataError, match="not a single folder name") as err:
        _run(root=root, out=out, test_glob="query/*", scenes=[scene])
    assert err.value.exit_code == 1
    assert sorted(p.name for p in tmp_path.rglob("*")) == before
    assert not Path("/tmp/abs-scene").exists() or scene != "/tmp/abs-scene"


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("file", "../../x.h5", "splits.test.shards[0].file: '../../x.h5' is not a shard file"),
        ("file", "/etc/passwd", "splits.test.shards[0].file: '/etc/passwd' is not a shard file"),
        ("frames", 41, "splits.test.frames: says 41 frames, its shards list"),
        ("mean", float("nan"), "mean: [nan, "),
    ],
)
def test_train_and_score_refuse_a_hand_edited_manifest_by_key(
    tiny_data, tmp_path, capsys, key, value, message
):
    data, scene = tiny_data
    shutil.copytree(data / scene, tmp_path / "data" / scene)
    path = tmp_path / "data" / scene / "manifest.json"
    m = json.loads(path.read_text())
    if key == "file":
        m["splits"]["test"]["shards"][0]["file"] = value
    elif key == "frames":
        m["splits"]["test"]["frames"] = value
    else:
        m["mean"][0] = value
    path.write_text(json.dumps(m))
    estimates = tmp_path / "est.txt"
    estimates.write_text("seq-03/frame-000000.color.png 1 0 0 0 0 0 0\n")
    run = [
        "train",
        "--data",
        str(tmp_path / "data"),
        "--scene",
        scene,
        "--out",
        str(tmp_path / "run"),
        "--encoder-weights",
        "none",
        "--no-progress",
        "--epochs",
        "1",
    ]
    score = ["score", str(estimates), "--truth", str(tmp_path / "data" / scene)]
    for argv in (run, score):
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert f"{path}: {message}" in err and "diverged" not in err, err
    assert not (tmp_path / "run" / "last.pt").exists()


@pytest.mark.parametrize("value", [0, 65535])
def test_train_novel_views_on_depth_without_measurements_stops_before_training(
    tiny_depth_data, tmp_path, capsys, value
):
    data, scene = tiny_depth_data
    copy = tmp_path / "data"
    shutil.copytree(data, copy)
    for shard in (copy / scene).glob("train-*.h5"):
        with h5py.File(shard, "r+") as f:
            f["depth"][...] = value
    argv = train_cli(copy, scene, tmp_path / "run", "--epochs", "1", "--novel-views", "0.5")
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert f"{copy}/{scene}: --novel-views: the depth maps leave no usable view" in err, err
    assert "Traceback" not in err and not (tmp_path / "run" / "config.json").exists()


def test_train_novel_views_that_round_to_no_frame_is_a_usage_error(tiny_data, tmp_path, capsys):
    data, scene = tiny_data
    argv = train_cli(data, scene, tmp_path / "run", "--epochs", "1", "--novel-views", "0.01")
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--novel-views 0.01 replaces round(0.01 x 8) = 0 frames of each batch of 8" in err
    assert "give at least 0.0625 (one frame)" in err and not (tmp_path / "run").exists()
