"""hgloc.evaluation.score: hand-made pose files with known errors give exactly those numbers."""

from __future__ import annotations

import csv
import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from hgloc.core.errors import DataError
from hgloc.data.readers.sevenscenes.layout import COLOR_FROM_DEPTH
from hgloc.evaluation.score import ScoreConfig, run_score, score
from hgloc.evaluation.score_inputs import normalise_name, read_estimates
from hgloc.geometry import invert_pose, matrix_to_pose
from tests.helpers import sevenscenes_pose_folder, tiny_checkpoint


def _w2c_line(name, angle_deg, centre, focal=None):
    """A benchmark line: a camera rotated by angle_deg about z at ``centre`` (world_to_cam)."""
    half = math.radians(angle_deg) / 2
    q = torch.tensor([[math.cos(half), 0.0, 0.0, math.sin(half)]], dtype=torch.float64)
    qi, ti = invert_pose(q, torch.tensor([centre], dtype=torch.float64))
    vals = [*qi[0].tolist(), *ti[0].tolist()] + ([focal] if focal else [])
    return name + " " + " ".join(f"{v:.12f}" for v in vals)


NAMES = [f"seq-03/frame-00000{i}.color.png" for i in range(4)]
CENTRES = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)]


@pytest.fixture
def files(tmp_path):
    truth = tmp_path / "chess_test.txt"  # the benchmark's pGT format: with the focal length
    truth.write_text("\n".join(_w2c_line(n, 0.0, c, 525.0) for n, c in zip(NAMES, CENTRES)) + "\n")
    est = tmp_path / "chess_mine.txt"
    est.write_text(
        "\n".join(
            [
                _w2c_line(NAMES[0], 0.0, CENTRES[0]),  # exact
                _w2c_line(NAMES[1], 0.0, (1.03, 0.0, 0.0)),  # 3 cm off
                _w2c_line(NAMES[2], 7.0, CENTRES[2]),  # 7 degrees off
                # NAMES[3] missing: a failure
                _w2c_line(
                    "seq-09/frame-000000.color.png", 0.0, (0.0, 0.0, 0.0)
                ),  # not in the truth
            ]
        )
        + "\n"
    )
    return truth, est


def test_known_errors_give_exactly_those_medians_and_recalls(files):
    truth, est = files
    (row,) = score(ScoreConfig(estimates=(str(est),), truth=str(truth)))
    assert (row["scene"], row["method"]) == ("chess", "mine")
    assert (row["frames"], row["scored"], row["missing"], row["extra"]) == (4, 3, 1, 1)
    assert row["missing_names"] == [NAMES[3]]
    # translation cm [0, 3, 0, inf], rotation deg [0, 0, 7, inf]
    assert row["median_translation_cm"] == pytest.approx(1.5, abs=1e-6)
    assert row["median_rotation_deg"] == pytest.approx(3.5, abs=1e-4)
    assert row["recall"] == pytest.approx({"5cm_5deg": 0.5, "10cm_10deg": 0.75, "25cm_2deg": 0.5})
    assert row["pose_error_recall"] == pytest.approx(0.5)  # max(cm, deg) <= 5: frames 0 and 1


def test_missing_frames_lower_the_recall(files, tmp_path):
    truth, est = files
    full = tmp_path / "chess_full.txt"
    full.write_text(est.read_text() + _w2c_line(NAMES[3], 0.0, CENTRES[3]) + "\n")
    rows = score(ScoreConfig(estimates=(str(est), str(full)), truth=str(truth)))
    by = {r["method"]: r for r in rows}
    assert by["full"]["missing"] == 0 and by["full"]["pose_error_recall"] == pytest.approx(0.75)
    assert by["mine"]["pose_error_recall"] < by["full"]["pose_error_recall"]


def test_hgloc_names_and_camera_to_world_json_lines_match_the_benchmark(files, tmp_path):
    truth, _ = files
    est = tmp_path / "chess_localize.jsonl"
    lines = [
        json.dumps({"image": f"chess/seq-03/frame-00000{i}", "q": [1, 0, 0, 0], "t": list(c)})
        for i, c in enumerate(CENTRES)
    ]
    est.write_text("\n".join(lines) + "\n")
    (row,) = score(ScoreConfig(estimates=(str(est),), truth=str(truth)))
    assert row["missing"] == 0 and row["extra"] == 0 and row["pose_error_recall"] == 1.0
    assert normalise_name("./seq-01/frame-000007") == "seq-01/frame-000007.color.png"


@pytest.mark.parametrize(
    "name",
    [
        "data/frame-000178.color.jpg",
        "data/frame-000178",
        "./data/frame-000178.color.jpg",
        "apt1/kitchen/data/frame-000178.color.jpg",
        "apt1-kitchen\\data\\frame-000178",
    ],
)
def test_twelvescenes_names_are_the_benchmarks(name):
    assert normalise_name(name) == "data/frame-000178.color.jpg"
    assert normalise_name("mydata/frame-000178.color.jpg") == "mydata/frame-000178.color.jpg"


def test_outputs_and_errors(files, tmp_path, capsys):
    truth, est = files
    out_json, out_png = tmp_path / "score.json", tmp_path / "score.png"
    run_score(
        ScoreConfig(estimates=(str(est),), truth=str(truth), json=str(out_json), plot=str(out_png))
    )
    printed = capsys.readouterr().out
    assert (
        "| mine | chess | 4 | 3 | 1 | 1 | 1.5 | 3.50 | 50.0% | 75.0% | 50.0% | 50.0% |" in printed
    )
    assert "1 frame(s) without an estimate" in printed
    report = json.loads(out_json.read_text())
    assert report["rows"][0]["missing_names"] == [NAMES[3]]
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    foreign = tmp_path / "notes.json"
    foreign.write_text('{"mine": true}\n')
    with pytest.raises(Exception, match="notes.json"):
        run_score(ScoreConfig(estimates=(str(est),), truth=str(truth), json=str(foreign)))
    assert foreign.read_text() == '{"mine": true}\n'
    (tmp_path / "fire_x.txt").write_text(est.read_text())
    with pytest.raises(DataError, match="no ground truth for scene 'fire'"):
        score(ScoreConfig(estimates=(str(tmp_path / "fire_x.txt"),), truth=str(tmp_path)))
    dup = tmp_path / "chess_dup.txt"
    dup.write_text(
        _w2c_line(NAMES[0], 0, CENTRES[0])
        + "\n"
        + _w2c_line("seq-03/frame-000000", 0, CENTRES[0])
        + "\n"
    )
    with pytest.raises(DataError, match="two poses for frame"):
        read_estimates(dup)


def test_cli_scores_and_a_missing_truth_is_a_named_error(files, tmp_path, capsys):
    from hgloc.cli.main import main

    truth, est = files
    assert main(["score", "--truth", str(truth), str(est)]) == 0
    assert "| mine | chess | 4 | 3 | 1 | 1 |" in capsys.readouterr().out
    assert main(["score", "--truth", str(tmp_path / "nope.txt"), str(est)]) == 1
    assert "nope.txt: ground truth not found" in capsys.readouterr().err


def test_eval_estimates_txt_scores_as_its_own_truth(tmp_path):
    # eval's estimates.txt (world-to-camera, benchmark names) against predictions.txt
    # (camera-to-world) of the same poses: every frame found, every error zero.
    from hgloc.evaluation.outputs import write_predictions

    q = torch.nn.functional.normalize(
        torch.randn(5, 4, generator=torch.Generator().manual_seed(0)), dim=-1
    )
    pred = {"q_pred": q, "t_pred": torch.randn(5, 3), "seq": [3] * 5, "frame": list(range(5))}
    write_predictions(tmp_path / "predictions.txt", pred)
    write_predictions(tmp_path / "estimates.txt", pred, "world_to_cam", warn=False)
    assert (tmp_path / "estimates.txt").read_text() != (tmp_path / "predictions.txt").read_text()
    (row,) = score(
        ScoreConfig(
            estimates=(str(tmp_path / "estimates.txt"),),
            truth=str(tmp_path / "predictions.txt"),
            truth_convention="cam_to_world",
        )
    )
    assert row["missing"] == 0 and row["extra"] == 0
    assert row["median_translation_cm"] < 1e-6 and row["median_rotation_deg"] < 1e-4


def _twelve_line(n, centre, *extra):
    """A 12-Scenes benchmark line of frame ``n``: an unrotated camera at ``centre``."""
    return " ".join(
        [f"data/frame-{n:06d}.color.jpg", "1 0 0 0", *(f"{-c:g}" for c in centre), *map(str, extra)]
    )


def test_twelvescenes_truth_files_split_their_scene_at_the_last_underscore(tmp_path):
    truth = tmp_path / "pgt"
    truth.mkdir()
    centres = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)]
    for scene in ("apt1_kitchen", "apt2_luke"):
        (truth / f"{scene}_test.txt").write_text(
            "".join(_twelve_line(n, c, 1167.8) + "\n" for n, c in enumerate(centres))
        )
    exact = "".join(_twelve_line(n, c) + "\n" for n, c in enumerate(centres))
    hloc, ours = tmp_path / "apt1_kitchen_hloc.txt", tmp_path / "apt1-kitchen_hgloc.txt"
    hloc.write_text(exact)
    ours.write_text(
        exact.replace("data/frame-000001.color.jpg 1 0 0 0 -1 ", "data/frame-000001 1 0 0 0 -1.02 ")
    )
    dsac = tmp_path / "apt2_luke_dsac_rgb.txt"  # DSAC*'s two extra values per line
    dsac.write_text("".join(_twelve_line(n, c, 0.5, 7) + "\n" for n, c in enumerate(centres)))
    rows = score(ScoreConfig(estimates=(str(hloc), str(ours), str(dsac)), truth=str(truth)))
    assert [(r["scene"], r["method"]) for r in rows] == [
        ("apt1_kitchen", "hloc"),
        ("apt1_kitchen", "hgloc"),
        ("apt2_luke", "dsac_rgb"),
    ]
    assert all(r["frames"] == r["scored"] == 2 and not r["extra"] for r in rows)
    assert rows[1]["median_translation_cm"] == pytest.approx(1.0)  # (0 + 2 cm) / 2
    assert rows[0]["pose_error_recall"] == rows[2]["pose_error_recall"] == 1.0


def _camera(centre, angle_deg=0.0):
    """A 4x4 world_from_cam: rotated by ``angle_deg`` about z, at ``centre``."""
    a = math.radians(angle_deg)
    T = np.eye(4)
    T[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    T[:3, 3] = centre
    return T


@pytest.fixture
def sevenscenes(tmp_path):
    """A 7-Scenes root of two scenes of pose files (chess: NAMES at CENTRES, fire: one frame)."""
    root = tmp_path / "7scenes"
    sevenscenes_pose_folder(root / "chess", {(3, i): _camera(c) for i, c in enumerate(CENTRES)})
    sevenscenes_pose_folder(root / "fire", {(2, 0): _camera((0.5, 0.5, 0.5))})
    return root


def test_a_sevenscenes_root_truth_gives_the_known_errors_per_scene(sevenscenes, files, tmp_path):
    _, est = files  # chess: exact, 3 cm off, 7 deg off, missing, and one extra frame
    fire = tmp_path / "runs" / "fire" / "eval" / "estimates.txt"  # its folder names the scene
    fire.parent.mkdir(parents=True)
    fire.write_text(_w2c_line("seq-02/frame-000000.color.png", 0.0, (0.5, 0.5, 0.53)) + "\n")
    rows = score(ScoreConfig(estimates=(str(est), str(fire)), truth=str(sevenscenes)))
    by = {r["scene"]: r for r in rows}
    assert (by["chess"]["method"], by["fire"]["method"]) == ("mine", "estimates")
    chess = by["chess"]
    assert (chess["frames"], chess["scored"], chess["missing"], chess["extra"]) == (4, 3, 1, 1)
    assert chess["median_translation_cm"] == pytest.approx(1.5, abs=1e-4)
    assert chess["median_rotation_deg"] == pytest.approx(3.5, abs=1e-4)
    assert chess["recall"] == pytest.approx({"5cm_5deg": 0.5, "10cm_10deg": 0.75, "25cm_2deg": 0.5})
    assert by["fire"]["median_translation_cm"] == pytest.approx(3.0, abs=1e-4)
    # One scene of the root: every estimate is scored against it, whatever its name.
    (row,) = score(ScoreConfig(estimates=(str(fire),), truth=str(sevenscenes / "chess")))
    assert row["scene"] == "chess" and row["missing"] == 4 and row["extra"] == 1
    with pytest.raises(DataError, match="no ground truth for scene 'office'"):
        other = tmp_path / "office_x.txt"
        other.write_text(est.read_text())
        score(ScoreConfig(estimates=(str(other),), truth=str(sevenscenes)))


def test_a_sevenscenes_folder_with_pose_source_dslam_is_the_rgb_camera(sevenscenes, tmp_path):
    depth_from_color = np.linalg.inv(np.array(COLOR_FROM_DEPTH))
    lines = []
    for name, c in zip(NAMES, CENTRES):
        q, t = invert_pose(*matrix_to_pose(torch.from_numpy(_camera(c) @ depth_from_color)))
        lines.append(" ".join([name, *(f"{v:.12f}" for v in [*q.tolist(), *t.tolist()])]))
    rgb = tmp_path / "chess_rgb.txt"
    rgb.write_text("\n".join(lines) + "\n")
    config = ScoreConfig(estimates=(str(rgb),), truth=str(sevenscenes / "chess"))
    (dslam,) = score(dataclasses.replace(config, pose_source="dslam"))
    assert dslam["median_translation_cm"] < 1e-6 and dslam["median_rotation_deg"] < 1e-4
    (original,) = score(config)  # pose.txt: the depth camera, 2.56 cm and 0.67 deg away
    assert original["median_translation_cm"] == pytest.approx(2.56, abs=0.01)
    assert original["median_rotation_deg"] == pytest.approx(0.67, abs=0.01)
    with pytest.raises(DataError, match="--pose-source sfm: a 7-Scenes folder gives"):
        score(dataclasses.replace(config, pose_source="sfm"))


def test_pose_source_is_refused_for_pose_files_and_a_folder_of_no_truth(files, tmp_path):
    truth, est = files
    with pytest.raises(DataError, match=r"chess_test.txt: --pose-source sfm picks a pose set"):
        score(ScoreConfig(estimates=(str(est),), truth=str(truth), pose_source="sfm"))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DataError, match=r"empty: ground truth not found \(a pose file, a folder"):
        score(ScoreConfig(estimates=(str(est),), truth=str(empty)))


def test_an_eval_scored_against_its_dataset_gives_exactly_the_evals_errors(
    tiny_data, tmp_path, capsys
):
    from hgloc.cli.main import main

    data, scene = tiny_data
    ckpt = tiny_checkpoint(tiny_data, tmp_path / "model.pt")
    out = tmp_path / "eval"
    assert (
        main(
            [
                "eval",
                "--checkpoint",
                str(ckpt),
                "--data",
                str(data),
                "--out",
                str(out),
                "--device",
                "cpu",
                "--progress",
                "off",
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    with open(out / "errors.csv") as f:
        errors = sorted(
            max(100 * float(r["translation_error_m"]), float(r["rotation_error_deg"]))
            for r in csv.DictReader(f)
        )
    raw = data.parent / "raw"  # the 7-Scenes folder it was prepared from
    for truth in (data, data / scene, raw, raw / scene):
        (row,) = score(ScoreConfig(estimates=(str(out / "estimates.txt"),), truth=str(truth)))
        assert row["scene"] == scene, truth
        assert row["frames"] == row["scored"] == summary["frames"] and not row["extra"]
        assert row["median_translation_cm"] == pytest.approx(
            100 * summary["median_translation_m"], abs=1e-3
        )
        assert row["median_rotation_deg"] == pytest.approx(summary["median_rotation_deg"], abs=1e-3)
        np.testing.assert_allclose(sorted(row["pose_errors"]), errors, atol=1e-3)
    capsys.readouterr()
    assert main(["score", "--truth", str(data), str(out / "estimates.txt")]) == 0
    assert f"| estimates | {scene} | {summary['frames']} | {summary['frames']} | 0 | 0 |" in (
        capsys.readouterr().out
    )
    assert (
        main(["score", "--truth", str(data), "--pose-source", "sfm", str(out / "estimates.txt")])
        == 1
    )
    assert "manifest.json: no pose set 'sfm'" in capsys.readouterr().err


# -- issue 29: the benchmark's rules, hgloc's own files, inputs read once, checked outputs ----


def _jsonl(path, centres, names=NAMES):
    """A camera-to-world JSON-lines file (what localize prints): unrotated cameras."""
    path.write_text(
        "".join(
            json.dumps({"image": n, "q": [1, 0, 0, 0], "t": list(c)}) + "\n"
            for n, c in zip(names, centres)
        )
    )
    return path


def test_recall_counts_errors_strictly_below_the_threshold(tmp_path):
    # Errors exactly at a threshold (25 cm, 6.25 cm: exact in binary) are not below it.
    truth = _jsonl(tmp_path / "chess_test.txt", [(0.0, 0.0, 0.0)] * 2)
    est = _jsonl(tmp_path / "chess_mine.jsonl", [(0.25, 0.0, 0.0), (0.0625, 0.0, 0.0)])
    (row,) = score(ScoreConfig(estimates=(str(est),), truth=str(truth), threshold=6.25))
    assert row["recall"]["25cm_2deg"] == 0.5  # 6.25 cm counts, 25 cm does not
    assert row["pose_error_recall"] == 0.0  # 6.25 is not below 6.25


def test_hgloc_outputs_are_scored_in_their_own_convention(tmp_path, capsys):
    # eval's predictions.txt and localize --format csv are camera-to-world: scored against
    # estimates.txt (the same poses world-to-camera) every error is zero.
    from hgloc.cli.main import main
    from hgloc.data.readers.posefile import write_poses
    from hgloc.evaluation.outputs import write_predictions

    g = torch.Generator().manual_seed(1)
    q = torch.nn.functional.normalize(torch.randn(4, 4, generator=g), dim=-1)
    pred = {
        "q_pred": q,
        "t_pred": torch.randn(4, 3, generator=g),
        "seq": [3] * 4,
        "frame": list(range(4)),
    }
    out = tmp_path / "eval"
    out.mkdir()
    write_predictions(out / "predictions.txt", pred)
    write_predictions(out / "estimates.txt", pred, "world_to_cam", warn=False)
    records = [
        {
            "image": f"chess/seq-03/frame-{i:06d}.color.png",
            "q": q[i].tolist(),
            "t": pred["t_pred"][i].tolist(),
        }
        for i in range(4)
    ]
    write_poses(tmp_path / "localize.csv", records, format="csv")
    for est in (out / "predictions.txt", tmp_path / "localize.csv"):
        (row,) = score(ScoreConfig(estimates=(str(est),), truth=str(out / "estimates.txt")))
        assert row["scored"] == 4 and row["median_translation_cm"] < 1e-6, est
        assert row["median_rotation_deg"] < 1e-4, est
    plain = tmp_path / "poses.txt"  # no header, names that are not the benchmark's
    plain.write_text("a.png 1 0 0 0 0 0 0\n")
    argv = ["score", "--truth", str(out / "estimates.txt"), str(plain)]
    assert main(argv) == 1
    assert "pass --convention cam_to_world or --convention world_to_cam" in capsys.readouterr().err
    assert main([*argv, "--convention", "cam_to_world"]) == 0


@pytest.mark.parametrize(
    "flag, value",
    [
        ("--threshold", "inf"),
        ("--threshold", "nan"),
        ("--threshold", "-1"),
        ("--threshold", "0"),
        ("--units-cm", "-100"),
        ("--units-cm", "inf"),
    ],
)
def test_threshold_and_units_must_be_finite_and_positive(files, capsys, flag, value):
    from hgloc.cli.main import main

    truth, est = files
    assert main(["score", "--truth", str(truth), str(est), flag, value]) == 2
    assert f"{flag} must be a finite number above 0, got {float(value)}" in capsys.readouterr().err


def test_bad_inputs_are_named_errors(files, tmp_path, capsys):
    from hgloc.cli.main import main

    truth, est = files
    empty = tmp_path / "chess_empty_test.txt"
    empty.write_text("# nothing\n")
    cases = {
        "holds no pose (nothing to score against)": [str(empty), str(est)],
        f"is the same file as {est}": [str(truth), str(est), str(_link(est, "chess_link.txt"))],
        f"holds the same poses as {est}": [str(truth), str(est), str(_copy(est, "chess_b.txt"))],
        "names frames of scene 'heads'": [
            str(truth),
            str(_jsonl(tmp_path / "h.jsonl", CENTRES, ["heads/" + n for n in NAMES])),
        ],
        "far.jsonl:1: camera centre 20000": [
            str(truth),
            str(_jsonl(tmp_path / "far.jsonl", [(2e4, 0, 0)])),
        ],
        "chess_far_test.txt:1: camera centre -20000": [
            str(_jsonl(tmp_path / "chess_far_test.txt", [(-2e4, 0, 0)])),
            str(est),
        ],
        "not a pose record (JSON nested too deeply)": [str(truth), str(_deep(tmp_path, 30000))],
        "line longer than 65536 characters": [str(truth), str(_deep(tmp_path, 100000))],
        "/dev/zero: is a device, not a pose file": [str(truth), "/dev/zero"],
    }
    for message, (t, *estimates) in cases.items():
        assert main(["score", "--truth", t, *estimates]) == 1, message
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, err


def _link(path, name):
    out = path.with_name(name)
    out.symlink_to(path)
    return out


def _copy(path, name):
    out = path.with_name(name)
    out.write_bytes(path.read_bytes())
    return out


def _deep(tmp_path, depth):
    path = tmp_path / f"deep{depth}.jsonl"
    path.write_text('{"image": "a", "q": ' + "[" * depth + "]" * depth + "}\n")
    return path


def test_outputs_are_checked_before_any_work(files, tmp_path, capsys):
    from hgloc.cli.main import main
    from hgloc.core.ownership import RECORD_NAME

    truth, est = files
    base = ["score", "--truth", str(truth), str(est)]
    png, pdf, report = tmp_path / "s.png", tmp_path / "s.pdf", tmp_path / "s.json"
    assert main([*base, "--plot", str(tmp_path / "s.jpg")]) == 2
    assert "--plot" in capsys.readouterr().err and not list(tmp_path.glob("s.*"))
    assert main([*base, "--plot", str(png), "--json", str(tmp_path / "nope" / "s.json")]) == 1
    assert "its folder" in capsys.readouterr().err and not png.exists()
    assert main([*base, "--plot", str(png), "--json", str(truth / "s.json")]) == 1
    assert "is not a folder" in capsys.readouterr().err and not png.exists()
    report.write_text('{"written_by": "hgloc score"}\n')  # looks like ours, is not recorded
    assert main([*base, "--plot", str(png), "--json", str(report)]) == 1
    assert f"{report}: exists and is not" in capsys.readouterr().err and not png.exists()
    report.unlink()
    for _ in range(2):  # a rerun replaces what it recorded writing
        assert main([*base, "--plot", str(pdf), "--json", str(report)]) == 0
        assert main([*base, "--plot", str(png)]) == 0
    assert pdf.read_bytes()[:5] == b"%PDF-" and png.read_bytes()[:4] == b"\x89PNG"
    assert json.loads(report.read_text())["rows"][0]["method"] == "mine"
    assert {"s.pdf", "s.png", "s.json"} <= set(
        json.loads((tmp_path / RECORD_NAME).read_text())["files"]
    )


def test_a_pipe_is_read_once_and_a_named_fifo_is_refused(files, tmp_path, capsys):
    import os
    import threading

    from hgloc.cli.main import main

    truth, est = files
    r, w = os.pipe()  # what bash's <(cat est) hands over: /dev/fd/N

    def feed():
        with os.fdopen(w, "wb") as f:
            f.write(est.read_bytes())

    writer = threading.Thread(target=feed, daemon=True)
    writer.start()
    try:
        assert main(["score", "--truth", str(truth), f"/dev/fd/{r}"]) == 0
    finally:
        writer.join(timeout=30)
        os.close(r)
    assert "| 4 | 3 | 1 | 1 | 1.5 | 3.50 |" in capsys.readouterr().out
    fifo = tmp_path / "fifo.txt"
    os.mkfifo(fifo)  # no writer: opening it to read would wait forever
    codes = []
    scorer = threading.Thread(
        target=lambda: codes.append(main(["score", "--truth", str(truth), str(fifo)])), daemon=True
    )
    scorer.start()
    scorer.join(timeout=30)
    if scorer.is_alive():  # release the blocked reader so that the suite goes on
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        scorer.join(timeout=30)
        pytest.fail("hgloc score waited for a writer of a named FIFO")
    assert codes == [1] and "is a named FIFO" in capsys.readouterr().err
