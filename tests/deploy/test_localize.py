"""hgloc.deploy.localize and ``hgloc localize``: per-file errors, batching, output formats."""

from __future__ import annotations

import io
import json
import os
import stat
import struct
import zlib
from pathlib import Path

import pytest
import torch
from torchvision.io import encode_png

from hgloc.checkpoint import load_checkpoint
from hgloc.cli.main import main
from hgloc.data.readers.posefile import HEADERS, read_poses, write_poses
from hgloc.deploy.formats import visloc_name
from hgloc.deploy.localize import MAX_ASPECT, LocalizeConfig, check_image, localize
from hgloc.evaluation.uncertainty import MAX_SAMPLES
from tests.helpers import dead_pid, temps, tiny_checkpoint


@pytest.fixture(scope="module")
def ckpt(tiny_data, tmp_path_factory):
    """An untrained model's checkpoint on the tiny scene's stats: crop 32, image size 32."""
    return tiny_checkpoint(tiny_data, tmp_path_factory.mktemp("localize") / "model.pt", epoch=0)


@pytest.fixture(scope="module")
def frames(tiny_data):
    data, scene = tiny_data
    return sorted((data.parent / "raw" / scene / "seq-03").glob("*.color.png"))


def _png_u8(path, h, w):
    g = torch.Generator().manual_seed(h * 10007 + w)
    img = torch.randint(0, 256, (3, h, w), dtype=torch.uint8, generator=g)
    path.write_bytes(encode_png(img).numpy().tobytes())
    return path


def _png16_rgb(path, img16: torch.Tensor):
    """Write a 16-bit RGB PNG by hand (torchvision encodes 8-bit only)."""
    c, h, w = img16.shape
    rows = img16.permute(1, 2, 0).numpy().astype(">u2").reshape(h, w * c)
    raw = b"".join(b"\0" + row.tobytes() for row in rows)

    def chunk(kind, body):
        return (
            struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))
        )

    ihdr = struct.pack(">IIBBBBB", w, h, 16, 2, 0, 0, 0)
    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw))
    path.write_bytes(png + chunk(b"IEND", b""))
    return path


def _bad_files(tmp_path, frames):
    folder = tmp_path / "folder.png"
    folder.mkdir()
    text = tmp_path / "notes.png"
    text.write_text("not an image\n")
    depth = frames[0].with_name(frames[0].name.replace("color", "depth"))
    return {
        "folder": (folder, "is a directory"),
        "missing": (tmp_path / "missing.png", "no such file"),
        "tiny": (
            _png_u8(tmp_path / "tiny.png", 1, 1),
            "image is 1x1; the smallest accepted smaller side is 32 pixels for this checkpoint",
        ),
        "sliver": (
            _png_u8(tmp_path / "sliver.png", 2000, 3),
            "image is 3x2000; the smallest accepted smaller side is 32 pixels for this checkpoint",
        ),
        "text": (text, "cannot decode image"),
        "empty": (tmp_path / "empty.png", "empty file"),
        "depth": (depth, "depth map"),
    }


def _cli(ckpt, frames, *extra):
    return main(
        ["localize", "--checkpoint", str(ckpt), "--device", "cpu", *extra, *map(str, frames)]
    )


def test_cli_reports_each_bad_file_and_localizes_the_rest(ckpt, frames, tmp_path, capsys):
    bad = _bad_files(tmp_path, frames)
    bad["empty"][0].write_bytes(b"")
    good = frames[:3]
    args = [
        str(bad["folder"][0]),
        str(good[0]),
        str(bad["missing"][0]),
        str(bad["tiny"][0]),
        str(good[1]),
        str(bad["sliver"][0]),
        str(bad["text"][0]),
        str(bad["empty"][0]),
        str(bad["depth"][0]),
        str(good[2]),
    ]
    code = main(
        ["localize", "--checkpoint", str(ckpt), "--device", "cpu", "--batch-size", "2", *args]
    )
    assert code == 1
    out, err = capsys.readouterr()
    records = [json.loads(line) for line in out.splitlines()]
    assert [r["image"] for r in records] == list(map(str, good))
    for r in records:
        assert list(r) == ["image", "q", "t"] and len(r["q"]) == 4 and len(r["t"]) == 3
        assert r["q"][0] >= 0 and abs(sum(v * v for v in r["q"]) - 1) < 1e-5
    lines = err.splitlines()
    assert len(lines) == len(bad)
    for (path, message), line in zip(
        [bad[k] for k in ("folder", "missing", "tiny", "sliver", "text", "empty", "depth")], lines
    ):
        assert line.startswith(f"hgloc localize: {path}: ") and message in line, line
    assert "aten" not in err and ".cpp" not in err


def test_all_good_exits_0(ckpt, frames, capsys):
    assert main(["localize", "--checkpoint", str(ckpt), "--device", "cpu", str(frames[0])]) == 0
    assert capsys.readouterr().err == ""


def test_library_yields_records_in_order(ckpt, frames, tmp_path):
    bad = _bad_files(tmp_path, frames)
    images = [frames[0], bad["folder"][0], frames[1], bad["tiny"][0]]
    records = list(localize(LocalizeConfig(checkpoint=ckpt, device="cpu", batch_size=16), images))
    assert [r["image"] for r in records] == list(map(str, images))
    assert ["error" in r for r in records] == [False, True, False, True]
    assert list(localize(LocalizeConfig(checkpoint=ckpt, device="cpu"), str(frames[0])))[0][
        "image"
    ] == str(frames[0])


def test_batching_gives_the_same_poses(ckpt, frames, tmp_path):
    images = [*frames[:3], tmp_path / "missing.png", *frames[3:7]]
    one = list(localize(LocalizeConfig(checkpoint=ckpt, device="cpu", batch_size=1), images))
    for batch_size in (3, 16):
        many = list(
            localize(LocalizeConfig(checkpoint=ckpt, device="cpu", batch_size=batch_size), images)
        )
        assert [r["image"] for r in many] == [r["image"] for r in one]
        for a, b in zip(one, many):
            assert ("error" in a) == ("error" in b)
            if "error" not in a:
                assert torch.allclose(torch.tensor(a["q"]), torch.tensor(b["q"]), atol=1e-5)
                assert torch.allclose(torch.tensor(a["t"]), torch.tensor(b["t"]), atol=1e-5)


def test_16bit_colour_png_is_reduced_like_prepare(ckpt, frames, tmp_path):
    from torchvision.io import decode_image

    img8 = decode_image(str(frames[0]))
    png16 = _png16_rgb(tmp_path / "deep.png", img8.to(torch.int32).mul(257).to(torch.uint16))
    a, b = localize(LocalizeConfig(checkpoint=ckpt, device="cpu"), [frames[0], png16])
    assert "error" not in b
    assert a["q"] == b["q"] and a["t"] == b["t"]


def test_check_image_limits():
    assert check_image(480, 640, 256, (224, 224)) is None
    assert "smallest accepted smaller side is 224 pixels" in check_image(200, 640, 256, (224, 224))
    too_wide = check_image(40, int(40 * MAX_ASPECT) + 40, 32, (32, 32))
    assert "aspect ratio 9.0:1" in too_wide and "at most 8:1" in too_wide
    assert check_image(40, int(40 * MAX_ASPECT), 32, (32, 32)) is None
    # A wide crop on a portrait image: the rescaled width cannot hold it.
    assert "cannot hold" in check_image(400, 300, 224, (224, 280))


def test_extreme_aspect_reported(ckpt, tmp_path):
    (rec,) = localize(
        LocalizeConfig(checkpoint=ckpt, device="cpu"), [_png_u8(tmp_path / "pano.png", 40, 400)]
    )
    assert "image is 400x40 (aspect ratio 10.0:1); at most 8:1 is accepted" == rec["error"]


def test_invalid_model_output_is_an_error(ckpt, frames, monkeypatch):
    import hgloc.deploy.localize as loc

    class Broken(torch.nn.Module):  # NaN for the first image, a zero quaternion for the second
        def forward(self, x):
            q = torch.zeros(len(x), 4)
            q[0] = float("nan")
            q[2:, 0] = 1.0
            return q, torch.zeros(len(x), 3)

    monkeypatch.setattr(loc, "model_from_checkpoint", lambda ckpt, path: Broken())
    records = list(localize(LocalizeConfig(checkpoint=ckpt, device="cpu"), frames[:3]))
    assert ["error" in r for r in records] == [True, True, False]
    assert "no valid pose" in records[0]["error"] and "no valid pose" in records[1]["error"]
    assert records[2]["q"] == [1.0, 0.0, 0.0, 0.0]


def test_bad_batch_size(ckpt, frames, capsys):
    with pytest.raises(ValueError, match="batch_size"):
        localize(LocalizeConfig(checkpoint=ckpt, batch_size=0), frames[:1])
    args = ["localize", "--checkpoint", str(ckpt), "--batch-size", "0", str(frames[0])]
    assert main(args) == 2
    assert "batch_size" in capsys.readouterr().err


def test_colmap_output_reads_back_as_the_camera_to_world_poses(ckpt, frames, tmp_path, capsys):
    assert _cli(ckpt, frames[:4]) == 0
    records = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    out = tmp_path / "sub" / "colmap.txt"
    assert _cli(ckpt, frames[:4], "--format", "colmap", "--output", str(out)) == 0
    assert "wrote 4 pose(s)" in capsys.readouterr().out
    names, q, t = read_poses(out, "world_to_cam")
    assert names == [r["image"] for r in records]
    q_ref = torch.tensor([r["q"] for r in records], dtype=torch.float64)
    t_ref = torch.tensor([r["t"] for r in records], dtype=torch.float64)
    assert torch.allclose(q, q_ref, atol=1e-6) and torch.allclose(t, t_ref, atol=1e-6)
    # The file holds world-to-camera poses: not the camera-to-world ones.
    _, q_raw, t_raw = read_poses(out, "cam_to_world")
    assert not torch.allclose(t_raw, t_ref, atol=1e-3)


def test_poses_and_csv_formats(ckpt, frames, tmp_path, capsys):
    assert _cli(ckpt, frames[:3]) == 0
    records = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    out = tmp_path / "poses.txt"
    assert _cli(ckpt, frames[:3], "--format", "poses", "--output", str(out)) == 0
    names, q, t = read_poses(out)
    assert names == [r["image"] for r in records]
    assert torch.allclose(
        q, torch.tensor([r["q"] for r in records], dtype=torch.float64), atol=1e-6
    )
    assert torch.allclose(
        t, torch.tensor([r["t"] for r in records], dtype=torch.float64), atol=1e-6
    )
    header, first = out.read_text().splitlines()[:2]
    assert header == HEADERS["cam_to_world"]  # score knows this file is camera-to-world
    first = first.split()
    assert (
        first[0] == records[0]["image"]
        and [float(v) for v in first[1:]] == records[0]["q"] + records[0]["t"]
    )
    capsys.readouterr()
    assert _cli(ckpt, frames[:3], "--format", "csv") == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "image,qw,qx,qy,qz,tx,ty,tz" and len(lines) == 4
    csv_file = tmp_path / "p.csv"
    csv_file.write_text("\n".join(lines) + "\n")
    assert read_poses(csv_file)[0] == names


def test_failed_files_still_write_the_others(ckpt, frames, tmp_path, capsys):
    out = tmp_path / "poses.txt"
    code = _cli(
        ckpt, [frames[0], tmp_path / "missing.png"], "--format", "poses", "--output", str(out)
    )
    assert code == 1
    assert "missing.png: no such file" in capsys.readouterr().err
    assert read_poses(out)[0] == [str(frames[0])]


def test_pose_formats_check_names_first(ckpt, frames, tmp_path, capsys):
    spaced = tmp_path / "a b.png"
    spaced.write_bytes(frames[0].read_bytes())
    assert _cli(ckpt, [spaced], "--format", "colmap") == 2
    assert "whitespace" in capsys.readouterr().err
    assert _cli(ckpt, [frames[0], frames[0]], "--format", "poses") == 2
    assert "given twice" in capsys.readouterr().err
    assert _cli(ckpt, [spaced, spaced]) == 0  # jsonl holds any name, repeated or not
    assert _cli(ckpt, [frames[0]], "--output", str(tmp_path)) == 1
    assert "is a directory" in capsys.readouterr().err


def test_samples_give_the_mean_pose_and_its_spread(ckpt, frames, tmp_path, capsys):
    assert _cli(ckpt, frames[:3], "--samples", "5") == 0
    records = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    for r in records:
        assert list(r) == ["image", "q", "t", "t_spread_m", "r_spread_deg"]
        assert r["t_spread_m"] > 0 and r["r_spread_deg"] > 0 and r["q"][0] >= 0
    # The mean pose does not depend on the batch an image is in.
    one = list(
        localize(LocalizeConfig(checkpoint=ckpt, device="cpu", batch_size=1, samples=5), frames[:3])
    )
    for a, b in zip(one, records):
        assert a["q"] == pytest.approx(b["q"], abs=1e-5) and a["t"] == pytest.approx(
            b["t"], abs=1e-5
        )
        assert a["t_spread_m"] == pytest.approx(b["t_spread_m"], abs=1e-5)
    plain = list(localize(LocalizeConfig(checkpoint=ckpt, device="cpu"), frames[:1]))[0]
    assert plain["q"] != records[0]["q"]
    out = tmp_path / "poses.txt"
    assert _cli(ckpt, frames[:3], "--samples", "5", "--format", "poses", "--output", str(out)) == 0
    names, q, t = read_poses(out)
    assert torch.allclose(
        t, torch.tensor([r["t"] for r in records], dtype=torch.float64), atol=1e-6
    )
    out = tmp_path / "poses.jsonl"
    assert _cli(ckpt, frames[:2], "--samples", "5", "--output", str(out)) == 0
    assert [json.loads(line) for line in out.read_text().splitlines()] == records[:2]


def test_samples_with_zero_dropout_and_bad_counts(ckpt, frames, tmp_path, capsys):
    from hgloc.checkpoint import load_checkpoint

    c = load_checkpoint(ckpt)
    c["model_config"] = {**c["model_config"], "dropout": 0.0}
    path = tmp_path / "nodrop.pt"
    torch.save(c, path)
    assert _cli(path, frames[:2], "--samples", "3") == 0  # dropout 0: a zero spread
    records = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert all(r["t_spread_m"] == 0 for r in records)
    assert _cli(ckpt, frames[:1], "--samples", "1") == 2
    assert "at least 2" in capsys.readouterr().err


def test_localize_config_matches_the_command_line(ckpt, frames):
    import argparse

    from hgloc.core.options import add_options, from_args
    from hgloc.deploy.localize import run_localize

    parser = add_options(argparse.ArgumentParser(), LocalizeConfig)
    config = from_args(
        LocalizeConfig, parser.parse_args(["--checkpoint", str(ckpt), "a.png", "b.png"])
    )
    assert config.images == (Path("a.png"), Path("b.png")) and config.format == "jsonl"
    assert (config.batch_size, config.device, config.samples, config.output) == (
        16,
        "auto",
        0,
        None,
    )
    out, err = io.StringIO(), io.StringIO()
    config = LocalizeConfig(
        checkpoint=ckpt, images=[frames[0], "missing.png"], device="cpu", format="csv"
    )
    assert run_localize(config, stdout=out, stderr=err) == (1, 1)
    assert out.getvalue().startswith("image,qw") and "missing.png: no such file" in err.getvalue()


@pytest.fixture
def run(tiny_run):
    """The tiny 1-epoch run (tests/conftest.py), trained once per session."""
    return tiny_run


def test_localize(tiny_data, run, tmp_path, capsys):
    data, scene = tiny_data
    frames = sorted((data.parent / "raw" / scene / "seq-03").glob("*.color.png"))[:3]
    missing = tmp_path / "missing.png"
    depth = frames[0].with_name(
        frames[0].name.replace("color", "depth")
    )  # 16-bit: refused, not fatal
    args = [str(depth), *map(str, frames), str(missing)]
    assert main(["localize", "--checkpoint", str(run / "final.pt"), *args]) == 1
    captured = capsys.readouterr()
    lines = [json.loads(line) for line in captured.out.splitlines()]
    assert [rec["image"] for rec in lines] == list(map(str, frames))
    assert all(len(rec["q"]) == 4 and len(rec["t"]) == 3 and rec["q"][0] >= 0 for rec in lines)
    assert "missing.png" in captured.err and "not an 8-bit colour image" in captured.err


# -- issue 22: the output rule, visloc, bounded --samples ----------------------------------


def _snapshot(*paths):
    return {p: p.read_bytes() for p in paths}


def test_output_refuses_the_checkpoint_inputs_and_foreign_files(ckpt, frames, tmp_path, capsys):
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes, not poses\n")
    before = _snapshot(ckpt, frames[0], notes)
    cases = [
        (ckpt, "is the checkpoint (--checkpoint)"),
        (frames[0], "is one of the input images"),
        (notes, "exists and is not a localize output (--format poses)"),
    ]
    for target, why in cases:
        assert _cli(ckpt, frames[:2], "--format", "poses", "--output", str(target)) == 1
        err = capsys.readouterr().err
        assert f"{target}: {why}" in err, err
        assert "refusing to replace" in err
    assert _snapshot(ckpt, frames[0], notes) == before
    # --output onto the checkpoint is refused in every format, jsonl included.
    assert _cli(ckpt, frames[:1], "--output", str(ckpt)) == 1
    assert f"{ckpt}: is the checkpoint" in capsys.readouterr().err
    assert _snapshot(ckpt) == {ckpt: before[ckpt]}


def test_output_refuses_fifos_and_symlinks_out_of_the_folder(ckpt, frames, tmp_path, capsys):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    assert _cli(ckpt, frames[:1], "--output", str(fifo)) == 1
    assert f"{fifo}: is a FIFO, not a regular file" in capsys.readouterr().err
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    outside = tmp_path / "outside.txt"
    outside.write_text("")  # empty: a pose list would be replaceable, the link is not
    (tmp_path / "sub").mkdir()
    link = tmp_path / "sub" / "poses.txt"
    link.symlink_to(outside)
    assert _cli(ckpt, frames[:1], "--format", "poses", "--output", str(link)) == 1
    assert f"{link}: is a symlink to {outside.resolve()}, outside its folder" in (
        capsys.readouterr().err
    )
    assert link.is_symlink() and outside.read_text() == ""


def test_output_replaces_its_own_file_and_keeps_it_when_nothing_came(
    ckpt, frames, tmp_path, capsys
):
    for fmt in ("poses", "csv", "jsonl", "visloc"):
        out = tmp_path / f"out.{fmt}"
        assert _cli(ckpt, frames[:2], "--format", fmt, "--output", str(out)) == 0
        assert _cli(ckpt, frames[:1], "--format", fmt, "--output", str(out)) == 0  # ours
        kept = out.read_bytes()
        assert _cli(ckpt, [tmp_path / "missing.png"], "--format", fmt, "--output", str(out)) == 1
        assert f"no pose to write: {out} was left as it was" in capsys.readouterr().err
        assert out.read_bytes() == kept
    never = tmp_path / "never.txt"
    assert _cli(ckpt, [tmp_path / "missing.png"], "--output", str(never)) == 1
    assert not never.exists() and temps(tmp_path) == []


def test_output_removes_the_stale_temp_of_a_killed_run(ckpt, frames, tmp_path):
    out = tmp_path / "poses.txt"
    stale = tmp_path / f".poses.txt.tmp-{dead_pid()}.txt"
    stale.write_text("half")
    live = tmp_path / f".poses.txt.tmp-{os.getppid()}.txt"
    live.write_text("a running writer's")
    assert _cli(ckpt, frames[:1], "--format", "poses", "--output", str(out)) == 0
    assert not stale.exists() and live.exists()


def test_visloc_output_scores_zero_against_the_same_poses(ckpt, frames, tmp_path, capsys):
    assert visloc_name(frames[0]) == f"seq-03/{frames[0].name}"
    assert visloc_name("a/b.png") == "a/b.png"
    assert _cli(ckpt, frames[:3]) == 0
    records = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    est = tmp_path / "scene_hgloc.txt"
    assert _cli(ckpt, frames[:3], "--format", "visloc", "--output", str(est)) == 0
    names = [line.split()[0] for line in est.read_text().splitlines()]
    assert names == [f"seq-03/{f.name}" for f in frames[:3]]
    truth = tmp_path / "scene_test.txt"
    write_poses(truth, [{**r, "image": visloc_name(r["image"])} for r in records], "world_to_cam")
    report = tmp_path / "score.json"
    assert main(["score", "--truth", str(truth), str(est), "--json", str(report)]) == 0
    row = json.loads(report.read_text())["rows"][0]
    assert row["scored"] == 3 and row["missing"] == 0
    assert row["median_translation_cm"] < 1e-3 and row["median_rotation_deg"] < 1e-3


def test_samples_are_capped_and_a_huge_image_size_is_named(ckpt, frames, tmp_path, capsys):
    assert _cli(ckpt, frames[:1], "--samples", str(MAX_SAMPLES + 1)) == 2
    assert f"samples must be at most {MAX_SAMPLES}" in capsys.readouterr().err
    c = load_checkpoint(ckpt)
    c["image_size"] = 10**6
    bad = tmp_path / "huge.pt"
    torch.save(c, bad)
    assert _cli(bad, frames[:1]) == 1
    assert f"{bad}: image_size 1000000 is outside 1 to 4096 pixels" in capsys.readouterr().err
