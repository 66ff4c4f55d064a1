"""hgloc.metrics: summaries, curves, Table-1 formatting and reference data."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from hgloc.geometry import quaternion_xyzw_to_wxyz
from hgloc.metrics import cumulative_curve, format_result, pose_errors, summarize
from hgloc.paper import PAPER_TABLE1, PAPER_TABLE1_AVERAGE, paper_result


def test_pose_errors_and_summary_are_sign_invariant():
    rot = Rotation.random(101, random_state=0)
    q_true = quaternion_xyzw_to_wxyz(torch.from_numpy(rot.as_quat()))
    q_pred = quaternion_xyzw_to_wxyz(
        torch.from_numpy((rot * Rotation.random(101, random_state=1)).as_quat())
    )
    t_true = torch.randn(101, 3, dtype=torch.float64)
    t_pred = t_true + 0.1
    te, re = pose_errors(q_pred, t_pred, q_true, t_true)
    te2, re2 = pose_errors(-q_pred, t_pred, q_true, t_true)
    assert torch.allclose(re, re2)
    assert summarize(te, re) == summarize(te2, re2)
    np.testing.assert_allclose(te.numpy(), np.full(101, np.sqrt(0.03)))


def test_summarize_values():
    t = torch.tensor([0.01, 0.02, 0.2, 0.5])
    r = torch.tensor([1.0, 7.0, 3.0, 20.0])
    s = summarize(t, r)
    assert s["frames"] == 4 and s["invalid_frames"] == 0
    assert s["median_translation_m"] == pytest.approx(0.11)
    assert s["median_rotation_deg"] == pytest.approx(5.0)
    assert s["mean_translation_m"] == pytest.approx(0.1825)
    assert s["mean_rotation_deg"] == pytest.approx(7.75)
    assert s["accuracy"] == {"0.05m_5deg": 0.25, "0.1m_10deg": 0.5, "0.25m_10deg": 0.75}
    assert summarize(t.numpy(), r.numpy(), thresholds=((1.0, 180.0),))["accuracy"] == {
        "1m_180deg": 1.0
    }


def test_summarize_rejects_bad_input():
    with pytest.raises(ValueError, match="empty"):
        summarize(torch.tensor([]), torch.tensor([]))
    with pytest.raises(ValueError, match="differ"):
        summarize(torch.zeros(3), torch.zeros(2))


def test_cumulative_curve():
    x, frac = cumulative_curve(np.array([0.1, 0.2, 0.3, 0.4]) - 1e-9, max_value=0.4, num=5)
    np.testing.assert_allclose(x, [0, 0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(frac, [0, 0.25, 0.5, 0.75, 1.0])
    assert (np.diff(cumulative_curve(np.random.default_rng(0).random(50))[1]) >= 0).all()


def test_format_result():
    assert format_result(0.23, 9.53) == "0.23m, 9.53°"
    assert format_result(0.25, None) == "0.25m, N/A"


def test_paper_table():
    assert paper_result("chess", "hourglasssum-pose") == (0.15, 6.17)
    assert paper_result("redkitchen", "Hourglass-Pose") == (0.27, 9.82)
    assert paper_result("average", "HourglassSum-Pose") == (0.23, 9.53)
    assert paper_result("synthroom", "hourglasssum-pose") is None
    assert paper_result("chess", "resnet34-pose") is None
    for method, rows in PAPER_TABLE1.items():
        assert len(rows) == 7
        # The printed averages agree with the per-scene medians to the paper's rounding.
        mean_t = np.mean([r[0] for r in rows.values()])
        assert abs(mean_t - PAPER_TABLE1_AVERAGE[method][0]) < 0.011, method


def test_pose_errors_nan_for_zero_quaternion_and_promote(dtype):
    q_true = torch.tensor([[1.0, 0, 0, 0]] * 3, dtype=dtype)
    q_pred = torch.tensor([[0.0, 0, 0, 0], [1.0, 0, 0, 0], [0.0, 0, 0, 1.0]], dtype=dtype)
    t = torch.zeros(3, 3, dtype=dtype)
    te, re = pose_errors(q_pred, t + 1, q_true, t)
    assert torch.isnan(re[0]) and re[1] == 0 and abs(re[2].item() - 180) < 1e-4
    assert torch.isfinite(te).all() and te.dtype == re.dtype == dtype
    # low precision computes in float32 and returns its dtype; mixed dtypes promote
    te, re = pose_errors(q_pred.half(), t.half(), q_true.half(), t.half())
    assert te.dtype == re.dtype == torch.float16 and torch.isnan(re[0])
    te, re = pose_errors(q_pred.float(), t.float(), q_true.double(), t.half())
    assert te.dtype == re.dtype == torch.float64


def test_summarize_counts_invalid_frames_as_infinitely_bad():
    nan = float("nan")
    t = torch.tensor([0.01, 0.02, nan, 0.5])
    r = torch.tensor([1.0, nan, 3.0, 20.0])
    s = summarize(t, r)
    assert s["frames"] == 4 and s["invalid_frames"] == 2
    assert s["median_translation_m"] == pytest.approx((0.02 + 0.5) / 2)  # [.01 .02 .5 inf]
    assert s["median_rotation_deg"] == pytest.approx((3.0 + 20.0) / 2)  # [1 3 20 inf]
    assert s["mean_translation_m"] == s["mean_rotation_deg"] == float("inf")
    # frame 1 has a tiny translation error but a NaN rotation: never accurate
    assert s["accuracy"] == {"0.05m_5deg": 0.25, "0.1m_10deg": 0.25, "0.25m_10deg": 0.25}
    assert summarize(t, r, thresholds=((float("inf"), float("inf")),))["accuracy"] == {
        "infm_infdeg": 0.5
    }


def test_summarize_all_invalid_never_looks_good():
    nan = torch.full((5,), float("nan"))
    s = summarize(nan, nan)
    assert s["invalid_frames"] == 5 and set(s["accuracy"].values()) == {0.0}
    assert s["median_translation_m"] == s["median_rotation_deg"] == float("inf")
    assert json.loads(json.dumps(s))["median_rotation_deg"] == float("inf")  # "Infinity"
    # A NaN translation alone also invalidates its frame.
    s = summarize(torch.tensor([nan[0], 0.0]), torch.tensor([0.0, 0.0]))
    assert s["invalid_frames"] == 1 and s["accuracy"]["0.05m_5deg"] == 0.5


def test_cumulative_curve_ignores_non_finite_for_grid_but_counts_them():
    x, frac = cumulative_curve(np.array([0.1, 0.2, np.nan, np.inf]) - 1e-9, num=3)
    np.testing.assert_allclose(x, [0, 0.1 - 1e-9, 0.2 - 1e-9])
    np.testing.assert_allclose(frac, [0, 0.25, 0.5])  # never 1: two frames are invalid
    x, frac = cumulative_curve(torch.full((4,), float("nan")), num=5)
    assert np.isfinite(x).all() and x[-1] == 1.0 and (frac == 0).all()
