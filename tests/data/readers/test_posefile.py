"""hgloc.data.readers.posefile: pose list / COLMAP / CSV / JSONL writers and their strict readers."""

from __future__ import annotations

import io
import math

import pytest
import torch

from hgloc.core.errors import DataError
from hgloc.data.readers.posefile import (
    HEADERS,
    NAMED_FORMATS,
    header_convention,
    name_problem,
    read_poses,
    scan_poses,
    write_poses,
)
from hgloc.geometry import canonical_quaternion, pose_to_matrix


def _records(n=6, seed=0):
    g = torch.Generator().manual_seed(seed)
    q = canonical_quaternion(torch.randn(n, 4, generator=g, dtype=torch.float64))
    t = 5 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    return [
        {"image": f"seq-01/frame-{i:06d}.color.png", "q": q[i].tolist(), "t": t[i].tolist()}
        for i in range(n)
    ]


def _arrays(records):
    q = torch.tensor([r["q"] for r in records], dtype=torch.float64)
    t = torch.tensor([r["t"] for r in records], dtype=torch.float64)
    return [r["image"] for r in records], q, t


@pytest.mark.parametrize("fmt", ["txt", "csv", "jsonl"])
@pytest.mark.parametrize("convention", ["cam_to_world", "world_to_cam"])
def test_round_trip(tmp_path, fmt, convention):
    records = _records()
    path = tmp_path / f"poses.{fmt}"
    assert write_poses(path, records, convention, fmt) == len(records)
    names, q, t = read_poses(path, convention)  # format detected
    ref_names, q_ref, t_ref = _arrays(records)
    assert names == ref_names
    assert q.dtype == torch.float64 and q.shape == (6, 4) and t.shape == (6, 3)
    assert (q - q_ref).abs().max() < 1e-6 and (t - t_ref).abs().max() < 1e-6
    assert read_poses(path, convention, fmt)[0] == names


def test_world_to_cam_is_the_inverse_pose(tmp_path):
    s = math.sqrt(0.5)
    rec = {"image": "a.png", "q": [s, 0.0, 0.0, s], "t": [1.0, 2.0, 1.5]}  # 90 deg about z
    path = tmp_path / "colmap.txt"
    write_poses(path, [rec], "world_to_cam")
    name, *vals = path.read_text().split()
    vals = torch.tensor([float(v) for v in vals], dtype=torch.float64)
    q, t = vals[:4], vals[4:]
    # The conjugate rotation, and t = -R^T c: R = Rz(90), R^T c = (2, -1, 1.5).
    assert name == "a.png"
    assert torch.allclose(q, torch.tensor([s, 0, 0, -s], dtype=torch.float64), atol=1e-9)
    assert torch.allclose(t, torch.tensor([-2.0, 1.0, -1.5], dtype=torch.float64), atol=1e-9)
    # The same as inverting the 4x4 matrix.
    T = pose_to_matrix(torch.tensor(rec["q"], dtype=torch.float64), torch.tensor(rec["t"]).double())
    assert torch.allclose(pose_to_matrix(q, t), torch.linalg.inv(T), atol=1e-9)


def test_plain_lines_and_csv_header(tmp_path):
    records = _records(2)
    buf = io.StringIO()
    assert write_poses(buf, records, format="csv") == 2
    lines = buf.getvalue().splitlines()
    assert lines[0] == "image,qw,qx,qy,qz,tx,ty,tz" and len(lines) == 3
    buf = io.StringIO()
    write_poses(buf, records)
    header, first = buf.getvalue().splitlines()[:2]
    assert header == HEADERS["cam_to_world"] and header_convention(header) == "cam_to_world"
    fields = first.split()
    assert fields[0] == records[0]["image"] and len(fields) == 8
    assert all(
        abs(float(a) - b) < 1e-9 for a, b in zip(fields[1:], records[0]["q"] + records[0]["t"])
    )
    assert NAMED_FORMATS["colmap"] == ("txt", "world_to_cam")
    assert NAMED_FORMATS["poses"] == ("txt", "cam_to_world")


def test_crlf_comments_blank_lines_bom_accepted(tmp_path):
    path = tmp_path / "p.txt"
    body = (
        "\ufeff# name qw qx qy qz tx ty tz\r\n\r\n"
        "a.png 1 0 0 0 1 2 3\r\n   \r\n  # another comment\r\n"
        "b.png -0.70710678 0 0 0.70710678 0 0 0\r\n"
    )
    path.write_bytes(body.encode("utf-8"))
    names, q, t = read_poses(path)
    assert names == ["a.png", "b.png"]
    assert torch.allclose(q[1], torch.tensor([0.5**0.5, 0, 0, -(0.5**0.5)], dtype=torch.float64))
    assert q[1, 0] >= 0 and t[0].tolist() == [1.0, 2.0, 3.0]
    csv_path = tmp_path / "p.csv"
    csv_path.write_bytes(b"# comment\r\nimage,qw,qx,qy,qz,tx,ty,tz\r\na.png,1,0,0,0,1,2,3\r\n\r\n")
    assert read_poses(csv_path)[0] == ["a.png"]


@pytest.mark.parametrize(
    "body, line, message",
    [
        ("a.png 1 0 0 0 1 2 3\nb.png 1 0 0 0 1 2\n", 2, "expected 8 columns"),
        ("# c\n\na.png 1 0 0 0 1 2 x\n", 3, "tz is not a number: 'x'"),
        ("a.png 1 0 0 0 nan 2 3\n", 1, "tx is not finite"),
        ("a.png 1 0 0 0 1 2 3\nb.png 0.9 0 0 0 1 2 3\n", 2, "quaternion norm is 0.9, not 1"),
        (
            "a.png 1 0 0 0 1 2 3\n\nb.png 1 0 0 0 1 2 3\na.png 1 0 0 0 1 2 3\n",
            4,
            "duplicate name 'a.png' (first on line 1)",
        ),
        ("a.png,1,0,0,0,1,2,3\n", 1, None),  # one column once split on whitespace
        ("image,qw,qx,qy,qz,tx,ty,tz\na.png,1,0,0,0,1,2\n", 2, "expected 8 columns"),
        ('{"image": "a.png", "q": [1, 0, 0, 0], "t": [1, 2]}\n', 1, "t 3"),
        ('{"image": "a.png", "error": "no such file"}\n', 1, "an error record"),
        ('{"image": "a.png", "q": [1, 0, 0, 0], "t": [1, 2, 3]}\nnot json\n', 2, "not a JSON"),
    ],
)
def test_strict_errors_name_file_and_line(tmp_path, body, line, message):
    path = tmp_path / "bad.txt"
    path.write_text(body)
    with pytest.raises(DataError) as err:
        read_poses(path)
    assert str(err.value).startswith(f"{path}:{line}: ")
    if message is not None:
        assert message in str(err.value)


def test_csv_needs_its_header(tmp_path):
    path = tmp_path / "p.csv"
    path.write_text("a.png,1,0,0,0,1,2,3\n")
    with pytest.raises(DataError, match=r"p\.csv:1: expected the CSV header"):
        read_poses(path, format="csv")


def test_unreadable_files(tmp_path):
    with pytest.raises(DataError, match="not found"):
        read_poses(tmp_path / "nope.txt")
    with pytest.raises(DataError, match="is a directory"):
        read_poses(tmp_path)
    (tmp_path / "bin.txt").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(DataError, match="UTF-8"):
        read_poses(tmp_path / "bin.txt")
    (tmp_path / "empty.txt").write_text("# nothing\n")
    names, q, t = read_poses(tmp_path / "empty.txt", "world_to_cam")
    assert names == [] and q.shape == (0, 4) and t.shape == (0, 3)


def test_writer_rejects_what_cannot_be_read_back(tmp_path):
    path = tmp_path / "out.txt"
    good = _records(1)[0]
    bad_cases = [
        ([{**good, "image": "a b.png"}], "whitespace"),
        ([{**good, "image": "#a.png"}], "comment"),
        ([good, good], "duplicate"),
        ([{"image": "x.png", "error": "no such file"}], "no pose"),
        ([{**good, "q": [2.0, 0, 0, 0]}], "norm"),
        ([{**good, "t": [float("inf"), 0, 0]}], "not finite"),
    ]
    for records, message in bad_cases:
        with pytest.raises(ValueError, match=message):
            write_poses(path, records)
        assert not path.exists() and not list(tmp_path.iterdir())  # atomic: nothing left
    with pytest.raises(ValueError, match="convention"):
        write_poses(path, [good], "cam_from_world")
    with pytest.raises(ValueError, match="format"):
        read_poses(path, format="xml")
    assert name_problem("a b.png", "jsonl") is None and name_problem("a,b.png", "csv") is None
    # jsonl holds any name; csv quotes commas and reads them back.
    write_poses(path, [{**good, "image": "a,b.png"}], format="csv")
    assert read_poses(path)[0] == ["a,b.png"]


def test_negative_w_is_canonicalised(tmp_path):
    path = tmp_path / "p.txt"
    write_poses(path, [{"image": "a.png", "q": [-1.0, 0, 0, 0], "t": [0, 0, 0]}])
    assert path.read_text().splitlines()[1].split()[1] == "1.0"


def test_extra_columns_reads_the_first_eight_and_is_off_by_default(tmp_path):
    # The benchmark's truth lists carry the focal length as a ninth column, DSAC*'s
    # estimates two more values; their evaluator reads the first eight.
    plain, wide = tmp_path / "plain.txt", tmp_path / "wide.txt"
    plain.write_text("a.png 0 1 0 0 1 2 3\nb.png 1 0 0 0 4 5 6\n")
    wide.write_text("a.png 0 1 0 0 1 2 3 525.0\nb.png 1 0 0 0 4 5 6 0.5 7\n")
    with pytest.raises(DataError, match=r"wide\.txt:1: expected 8 columns .*, got 9"):
        read_poses(wide)
    for convention in ("cam_to_world", "world_to_cam"):
        names, q, t = read_poses(wide, convention, extra_columns=True)
        want = read_poses(plain, convention)
        assert names == want[0] and torch.equal(q, want[1]) and torch.equal(t, want[2])
    csv_path = tmp_path / "wide.csv"
    csv_path.write_text("image,qw,qx,qy,qz,tx,ty,tz\na.png,1,0,0,0,1,2,3,525\n")
    assert read_poses(csv_path, extra_columns=True)[2].tolist() == [[1.0, 2.0, 3.0]]
    short = tmp_path / "short.txt"
    short.write_text("a.png 1 0 0 0 1 2\n")
    with pytest.raises(DataError, match=r"short\.txt:1: expected at least 8 columns .*, got 7"):
        read_poses(short, extra_columns=True)


def test_hgloc_files_declare_their_convention_and_a_contradiction_is_an_error(tmp_path):
    records = _records(2)
    expected = {
        ("txt", "cam_to_world"): "cam_to_world",
        ("csv", "world_to_cam"): "world_to_cam",
        ("txt", "world_to_cam"): None,
        ("csv", "cam_to_world"): None,
        ("jsonl", "cam_to_world"): None,
    }
    for (fmt, convention), declared in expected.items():
        path = tmp_path / f"{convention}.{fmt}"
        write_poses(path, records, convention, fmt)
        rows = scan_poses(path)
        assert (rows.format, rows.declared) == (fmt, declared)
        assert rows.lines[0] == 1 + (declared is not None) + (fmt == "csv")
        q, t = rows.camera_to_world(convention)
        assert (t - torch.tensor([r["t"] for r in records], dtype=torch.float64)).abs().max() < 1e-6
    with pytest.raises(
        DataError,
        match=r"cam_to_world\.txt: its header says the poses are "
        "cam_to_world, not world_to_cam",
    ):
        read_poses(tmp_path / "cam_to_world.txt", "world_to_cam")


def test_reads_are_bounded_and_deep_json_is_a_named_error(tmp_path):
    deep = tmp_path / "deep.jsonl"
    deep.write_text('{"image": "a.png", "q": ' + "[" * 30000 + "]" * 30000 + "}\n")
    with pytest.raises(DataError, match=r"deep\.jsonl:1: not a pose record \(JSON nested"):
        read_poses(deep)
    long = tmp_path / "long.txt"
    long.write_text("a.png " + "1" * 70000 + "\n")
    with pytest.raises(DataError, match=r"long\.txt:1: line longer than 65536 characters"):
        read_poses(long)
    with pytest.raises(DataError, match=r"/dev/zero: is a device, not a pose file"):
        read_poses("/dev/zero")
