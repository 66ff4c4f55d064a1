"""hgloc.evaluation.score: hand-made pose files with known errors give exactly those numbers."""

from __future__ import annotations

import json
import math

import pytest
import torch

from hgloc.errors import DataError
from hgloc.evaluation.score import ScoreConfig, normalise_name, read_estimates, run_score, score
from hgloc.geometry import invert_pose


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
    est.write_text("\n".join([
        _w2c_line(NAMES[0], 0.0, CENTRES[0]),            # exact
        _w2c_line(NAMES[1], 0.0, (1.03, 0.0, 0.0)),      # 3 cm off
        _w2c_line(NAMES[2], 7.0, CENTRES[2]),            # 7 degrees off
        # NAMES[3] missing: a failure
        _w2c_line("seq-09/frame-000000.color.png", 0.0, (0.0, 0.0, 0.0)),  # not in the truth
    ]) + "\n")  # fmt: skip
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
    lines = [json.dumps({"image": f"chess/seq-03/frame-00000{i}", "q": [1, 0, 0, 0],
                         "t": list(c)}) for i, c in enumerate(CENTRES)]  # fmt: skip
    est.write_text("\n".join(lines) + "\n")
    (row,) = score(ScoreConfig(estimates=(str(est),), truth=str(truth)))
    assert row["missing"] == 0 and row["extra"] == 0 and row["pose_error_recall"] == 1.0
    assert normalise_name("./seq-01/frame-000007") == "seq-01/frame-000007.color.png"


@pytest.mark.parametrize(
    "name",
    ["data/frame-000178.color.jpg", "data/frame-000178", "./data/frame-000178.color.jpg",
     "apt1/kitchen/data/frame-000178.color.jpg", "apt1-kitchen\\data\\frame-000178"],
)  # fmt: skip
def test_twelvescenes_names_are_the_benchmarks(name):
    assert normalise_name(name) == "data/frame-000178.color.jpg"
    assert normalise_name("mydata/frame-000178.color.jpg") == "mydata/frame-000178.color.jpg"


def test_outputs_and_errors(files, tmp_path, capsys):
    truth, est = files
    out_json, out_png = tmp_path / "score.json", tmp_path / "score.png"
    run_score(ScoreConfig(estimates=(str(est),), truth=str(truth), json=str(out_json),
                          plot=str(out_png)))  # fmt: skip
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
    dup.write_text(_w2c_line(NAMES[0], 0, CENTRES[0]) + "\n"
                   + _w2c_line("seq-03/frame-000000", 0, CENTRES[0]) + "\n")  # fmt: skip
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
    (row,) = score(ScoreConfig(estimates=(str(tmp_path / "estimates.txt"),),
                               truth=str(tmp_path / "predictions.txt"),
                               truth_convention="cam_to_world"))  # fmt: skip
    assert row["missing"] == 0 and row["extra"] == 0
    assert row["median_translation_cm"] < 1e-6 and row["median_rotation_deg"] < 1e-4
