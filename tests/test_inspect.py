"""`pbrmap inspect` end to end (a subprocess, as a user runs it)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from test_io_fixtures import (
    COLOR,
    COLOR_INFO,
    DEPTH,
    DETS,
    FORMATS,
    GPS,
    POSE,
    TF_STATIC,
    flight_counts,
    write_flight,
)


def run(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pbrcli", "inspect", *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def one_line_error(out: subprocess.CompletedProcess[str], path: Path, code: int = 1) -> str:
    assert out.returncode == code, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
    assert str(path) in lines[0]
    return lines[0]


@pytest.mark.parametrize("fmt", FORMATS)
def test_inspect_json_counts_and_roles_every_format(tmp_path: Path, fmt: str) -> None:
    family = "vision_msgs" if fmt in ("ros2-mcap", "mcap") else "darknet"
    path = write_flight(tmp_path / "flight", fmt, n=3, family=family, compressed=fmt == "ros2-sqlite3")
    out = run(path, "--json")
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout)
    assert {t["name"]: t["count"] for t in rep["topics"]} == flight_counts(3)
    assert rep["message_count"] == sum(flight_counts(3).values())
    assert rep["roles"] == {"pose": POSE, "camera_info": COLOR_INFO, "color": COLOR, "depth": DEPTH,
                            "detections": DETS, "gps": GPS, "tf_static": TF_STATIC, "tf": None, "rangefinder": None}
    assert rep["probes"]["color"].startswith("64x48")
    assert rep["probes"]["camera_info"].startswith("64x48, fx=50.0")
    assert rep["probes"]["detections"] == "first message: 1 boxes"
    assert rep["capabilities"][0] == "replay can run from the logged detections"
    assert rep["warnings"] == []


def test_inspect_text_looks_like_ros2_bag_info(tmp_path: Path) -> None:
    path = write_flight(tmp_path / "flight", "ros1", n=2)
    out = run(path)
    assert out.returncode == 0, out.stderr
    text = out.stdout
    for key in ("Files:", "Bag size:", "Storage id:        ros1", "Duration:          0.150 s", "Start:", "End:",
                "Messages:          21", "Topic information:", "Roles:", "Replay:"):
        assert key in text, key
    row = next(line for line in text.splitlines() if line.strip().startswith(POSE))
    assert "geometry_msgs/msg/PoseStamped" in row and " 4 " in row and "Hz" in row
    assert "why: the MAVROS local position" in text


def test_inspect_merges_bags_and_takes_topic_overrides(tmp_path: Path) -> None:
    a = write_flight(tmp_path / "a", "ros1", n=2)
    b = write_flight(tmp_path / "b", "ros1", n=1)
    out = run(a, b, "--json", "--topic", "pose=/mavros/setpoint_position/local")
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout)
    assert rep["files"] == [str(a), str(b)]
    assert {t["name"]: t["count"] for t in rep["topics"]}[POSE] == 4 + 2
    assert rep["roles"]["pose"] == "/mavros/setpoint_position/local" and "--topic" in rep["reasons"]["pose"]
    bad = run(a, "--topic", "pose=/nope")
    assert bad.returncode == 2 and "/nope" in bad.stderr and "Traceback" not in bad.stderr
    bad2 = run(a, "--topic", "pose")
    assert bad2.returncode == 2 and "ROLE=NAME" in bad2.stderr


def test_inspect_errors_are_one_line_exit_1(tmp_path: Path) -> None:
    missing = tmp_path / "missing.bag"
    assert "no such file" in one_line_error(run(missing), missing)
    good = write_flight(tmp_path / "good", "ros1", n=2)
    truncated = tmp_path / "truncated.bag"
    truncated.write_bytes(good.read_bytes()[:3000])
    one_line_error(run(truncated), truncated)
    corrupt = tmp_path / "corrupt.mcap"
    corrupt.write_bytes(b"\x89MCAP0\r\n" + b"\x00garbage" * 100)
    one_line_error(run(corrupt), corrupt)
    empty = tmp_path / "empty.bag"
    from pbrcli.io.writer import LogWriter

    with LogWriter(empty, "ros1"):
        pass
    assert "no messages" in one_line_error(run(empty), empty)
    zero = tmp_path / "zero.bag"
    zero.write_bytes(b"")
    assert "empty" in one_line_error(run(zero), zero)
