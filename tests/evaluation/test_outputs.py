"""hgloc.evaluation.outputs: the files hgloc eval writes, their writers, the record that lets them be replaced, and the recognisers of their formats."""

from __future__ import annotations

import csv
import json

import pytest
import torch

from hgloc.core.errors import HglocError
from hgloc.data.readers.posefile import read_poses
from hgloc.evaluation import outputs as results


def _pred(n: int = 3, spread: bool = False) -> dict:
    g = torch.Generator().manual_seed(0)
    q = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1).abs()
    pred = {
        "q_pred": q,
        "t_pred": torch.randn(n, 3, generator=g),
        "q_true": q.flip(0),
        "t_true": torch.randn(n, 3, generator=g),
        "seq": torch.full((n,), 3),
        "frame": torch.arange(n),
    }
    if spread:
        pred["t_spread_m"], pred["r_spread_deg"] = torch.rand(n, generator=g), torch.rand(n)
    return pred


def test_frame_name_is_the_7scenes_file_name():
    assert results.frame_name(3, 12) == "seq-03/frame-000012.color.png"


def test_twelvescenes_frames_get_the_benchmarks_names(tmp_path):
    assert results.frame_name(0, 178, "12scenes") == "data/frame-000178.color.jpg"
    assert results.frame_name(3, 12, "cambridge") == "seq-03/frame-000012.color.png"
    path = tmp_path / "estimates.txt"
    assert results.write_predictions(path, _pred(2), "world_to_cam", dataset="12scenes") == 2
    names, _, _ = read_poses(path, "world_to_cam")
    assert names == ["data/frame-000000.color.jpg", "data/frame-000001.color.jpg"]


@pytest.mark.parametrize("spread", [False, True])
def test_errors_csv_columns_and_recogniser(tmp_path, spread):
    path = tmp_path / "errors.csv"
    pred = _pred(spread=spread)
    results.write_errors(path, pred, torch.tensor([0.1, 0.2, 0.3]), torch.tensor([1.0, 2.0, 3.0]))
    rows = list(csv.DictReader(path.open()))
    assert list(rows[0])[:4] == list(results.CSV_HEADER) and len(rows) == 3
    assert rows[2]["frame"] == "2" and rows[1]["translation_error_m"] == "0.200000"
    assert (set(results.SPREAD_COLUMNS) <= rows[0].keys()) == spread
    assert results.is_our_errors_csv(path)
    path.write_text("seq,frame\n")
    assert not results.is_our_errors_csv(path)


def test_summary_recogniser(tmp_path):
    path = tmp_path / "summary.json"
    results.write_summary(path, {"scene": "chess", "frames": 3})
    assert json.loads(path.read_text()) == {"scene": "chess", "frames": 3}
    assert results.is_our_summary(path)
    for foreign in ("[1, 2]\n", '{"scene": "chess"}\n', "not json"):
        path.write_text(foreign)
        assert not results.is_our_summary(path)
    with pytest.raises(HglocError, match="exists and is not a file hgloc eval wrote"):
        results.write_summary(path, {"scene": "chess", "frames": 3})
    assert path.read_text() == "not json"
    assert not results.is_our_summary(tmp_path / "missing.json")


def test_predictions_leave_out_non_finite_poses(tmp_path):
    path = tmp_path / "predictions.txt"
    pred = _pred()
    pred["t_pred"][1] = float("nan")
    with pytest.warns(UserWarning, match="1 frame\\(s\\) without a finite predicted pose"):
        assert results.write_predictions(path, pred) == 2
    names, q, t = read_poses(path)
    assert names == ["seq-03/frame-000000.color.png", "seq-03/frame-000002.color.png"]
    assert torch.allclose(t.float(), pred["t_pred"][[0, 2]], atol=1e-6)
    assert results.is_our_pose_list(path)
    path.write_bytes(b"")
    assert results.is_our_pose_list(path)
    path.write_bytes(b"\x00\x01")
    assert not results.is_our_pose_list(path)


def test_output_files_and_check_outputs(tmp_path):
    assert "uncertainty.png" not in results.output_files()
    assert results.output_files(samples=4)[-1] == "uncertainty.png"
    out = tmp_path / "eval"
    results.check_outputs(out)  # a folder that does not exist yet is fine
    assert not out.exists()
    out.mkdir()
    (out / "cdf.png").mkdir()
    with pytest.raises(HglocError, match="cdf.png: is a folder"):
        results.check_outputs(out)
    (out / "cdf.png").rmdir()
    (out / "predictions.txt").write_bytes(b"\x00")
    with pytest.raises(HglocError, match="predictions.txt: exists and is not a file hgloc eval"):
        results.check_outputs(out)
    (tmp_path / "file").write_text("x")
    with pytest.raises(HglocError):
        results.check_outputs(tmp_path / "file")


def _published(n: int) -> str:
    """A pose file as the benchmark publishes them (``chess_hloc.txt``): name, q, t."""
    return "".join(f"seq-03/frame-{i:06d}.color.png 1 0 0 0 0.1 0.2 0.3\n" for i in range(n))


def test_writers_record_their_files_and_refuse_a_published_pose_list(tmp_path):
    """A published chess_hloc.txt copied in as estimates.txt reads as a pose list: it was replaced."""
    from hgloc.core.ownership import read_record

    out = tmp_path / "eval"
    out.mkdir()
    published = out / "estimates.txt"
    published.write_text(_published(5))
    before = published.read_bytes()
    assert results.is_our_pose_list(published)  # its shape says "ours": no proof
    with pytest.raises(HglocError, match=f"{published}: exists and is not a file hgloc eval"):
        results.check_outputs(out)
    with pytest.raises(HglocError, match="remove it or pick another --out"):
        results.write_predictions(published, _pred(), "world_to_cam", warn=False)
    assert published.read_bytes() == before
    published.unlink()
    results.write_summary(out / "summary.json", {"scene": "chess", "frames": 3})
    results.write_errors(out / "errors.csv", _pred(), torch.zeros(3), torch.zeros(3))
    results.write_predictions(out / "predictions.txt", _pred())
    results.write_predictions(published, _pred(), "world_to_cam", warn=False)
    assert set(read_record(out)) == {
        "summary.json",
        "errors.csv",
        "predictions.txt",
        "estimates.txt",
    }
    results.check_outputs(out)  # a rerun replaces its own files
    results.write_summary(out / "summary.json", {"scene": "fire", "frames": 3})
    (out / "errors.csv").write_text((out / "errors.csv").read_text() + "3,1,0,0\n")  # edited
    with pytest.raises(HglocError, match="errors.csv: exists and is not"):
        results.check_outputs(out)


def test_eval_refuses_a_published_estimates_file_and_reruns_over_its_own(
    tiny_data, tiny_run, tmp_path, capsys
):
    from hgloc.cli.main import main
    from hgloc.core.ownership import read_record

    data, _ = tiny_data
    out = tmp_path / "eval"
    out.mkdir()
    published = out / "estimates.txt"
    published.write_text(_published(2000))
    before = published.read_bytes()
    argv = [
        "eval",
        "--checkpoint",
        str(tiny_run / "final.pt"),
        "--data",
        str(data),
        "--out",
        str(out),
        "--device",
        "cpu",
        "--progress",
        "off",
    ]
    assert main(argv) == 1
    assert f"{published}: exists and is not" in capsys.readouterr().err
    assert published.read_bytes() == before and sorted(p.name for p in out.iterdir()) == [
        "estimates.txt"
    ]
    published.unlink()
    assert main(argv) == 0 and main(argv) == 0  # the rerun replaces what the first wrote
    written = {p.name for p in out.iterdir()} - {".hgloc-outputs.json"}
    assert written == set(results.output_files()) == set(read_record(out))
