"""MOT-Challenge text I/O and the ``pbrmap track-boxes`` command."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from pbrcli.cli import cli
from pbrcli.errors import PbrmapError
from pbrcli.io.mot import format_tracks, read_detections, write_tracks


def test_read_comma_and_whitespace_and_empty_frames(tmp_path: Path) -> None:
    p = tmp_path / "det.txt"
    p.write_text("# comment\n3,-1,10,20,30,40,0.5,-1,-1,-1\n\n1 -1 1.5 2 3 4 0.9\n1,-1,0,0,1,1\n")
    d = read_detections(p)
    assert d.frames.tolist() == [1, 1, 3] and d.last_frame == 3
    np.testing.assert_array_equal(d.boxes, [[1.5, 2, 4.5, 6], [0, 0, 1, 1], [10, 20, 40, 60]])
    assert d.scores.tolist() == [0.9, 1.0, 0.5]
    frames = list(d.by_frame())
    assert [f for f, _, _ in frames] == [1, 2, 3]
    assert [len(b) for _, b, _ in frames] == [2, 0, 1]


@pytest.mark.parametrize(
    ("row", "problem"),
    [("1,-1,1,2,3", "at least 6 columns"), ("1,-1,a,2,3,4,1", "not a number"),
     ("0,-1,1,2,3,4,1", "frame must be"), ("1.5,-1,1,2,3,4,1", "frame must be"),
     ("1,-1,1,2,-3,4,1", "positive"), ("1,-1,nan,2,3,4,1", "non-finite")],
)
def test_bad_rows_name_file_and_line(tmp_path: Path, row: str, problem: str) -> None:
    p = tmp_path / "det.txt"
    p.write_text("1,-1,1,2,3,4,1\n" + row + "\n")
    with pytest.raises(PbrmapError) as err:
        read_detections(p)
    assert str(p) in str(err.value) and "line 2" in str(err.value) and problem in str(err.value)


def test_missing_file_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(PbrmapError, match="no such"):
        read_detections(tmp_path / "nope.txt")


def test_write_format_is_sorts(tmp_path: Path) -> None:
    lines = format_tracks(7, np.array([12, 3]), np.array([[1.004, 2.0, 11.0, 22.5], [0.0, 0.0, 5.126, 6.0]]))
    write_tracks(tmp_path / "t.txt", lines)
    assert (tmp_path / "t.txt").read_text() == (
        "7,12,1.00,2.00,10.00,20.50,1,-1,-1,-1\n7,3,0.00,0.00,5.13,6.00,1,-1,-1,-1\n")


def _det_file(path: Path, n_frames: int) -> None:
    # Two boxes walking right; frame 4 has no detection.
    rows = [f"{f},-1,{10 + 3 * f},50,40,80,0.9,-1,-1,-1\n{f},-1,{300 - 3 * f},60,30,60,0.8,-1,-1,-1\n"
            for f in range(1, n_frames + 1) if f != 4]
    path.write_text("".join(rows))


def test_track_boxes_file_and_folder_with_and_without_carried_ids(tmp_path: Path) -> None:
    src = tmp_path / "dets"
    src.mkdir()
    _det_file(src / "A.txt", 10)
    _det_file(src / "B.txt", 10)
    runner = CliRunner()
    res = runner.invoke(cli, ["track-boxes", str(src / "A.txt"), "-o", str(tmp_path / "a.txt")])
    assert res.exit_code == 0, res.output
    rows = [r.split(",") for r in (tmp_path / "a.txt").read_text().splitlines()]
    # min_hits 3 with the start-up quirk: frames 1-3 reported, frame 4 empty,
    # max_age 1 keeps the tracks through it, but their hit streak restarts in
    # frame 5 and reaches 3 again in frame 7.
    assert sorted({int(r[0]) for r in rows}) == [1, 2, 3, 7, 8, 9, 10]
    assert {r[1] for r in rows} == {"1", "2"}

    res = runner.invoke(cli, ["track-boxes", str(src), "-o", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    ids_b = {line.split(",")[1] for line in (tmp_path / "out" / "B.txt").read_text().splitlines()}
    assert ids_b == {"1", "2"}
    res = runner.invoke(cli, ["track-boxes", str(src), "-o", str(tmp_path / "carry"), "--carry-ids"])
    assert res.exit_code == 0, res.output
    ids_b = {line.split(",")[1] for line in (tmp_path / "carry" / "B.txt").read_text().splitlines()}
    assert ids_b == {"3", "4"}


def test_track_boxes_output_folder_by_trailing_slash(tmp_path: Path) -> None:
    _det_file(tmp_path / "S.txt", 5)
    res = CliRunner().invoke(cli, ["track-boxes", str(tmp_path / "S.txt"), "-o", str(tmp_path / "new") + "/"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "new" / "S.txt").read_text().startswith("1,2,")


def test_track_boxes_bad_input_is_one_line_exit_1(tmp_path: Path) -> None:
    from pbrcli.cli import main

    bad = tmp_path / "bad.txt"
    bad.write_text("1,-1,1,2,3\n")
    with pytest.raises(SystemExit) as ex:
        main(["track-boxes", str(bad), "-o", str(tmp_path / "o.txt")])
    assert ex.value.code == 1
    assert not (tmp_path / "o.txt").exists()
