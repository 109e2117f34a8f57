"""Determinism beyond test_replay_cli's check: a ROS 2 MCAP log and a damaged (salvaged) log, with the
recording on, in two processes with different hash seeds and working folders, give byte-identical RUNs."""

from __future__ import annotations

from pathlib import Path

import faults
import pytest

pytestmark = pytest.mark.slow

SAME = ("targets.json", "events.jsonl", "run.json", "poses.npy", "config.toml")


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, faults.SimLog]:
    root = tmp_path_factory.getbasetemp() / "reliability_logs"
    return {fmt: faults.sim_log(root, fmt) for fmt in ("ros1", "ros2-mcap")}


def _replay_twice(log: Path, tmp: Path) -> tuple[Path, Path]:
    runs = []
    for k, seed in enumerate(("1", "2")):
        cwd = tmp / f"cwd{k}"
        cwd.mkdir()
        run = tmp / f"run{k}"
        code, _, err, _ = faults.run_pbrmap(["replay", str(log), "-o", str(run), "-q"], cwd=cwd,
                                            env={"PYTHONHASHSEED": seed})
        assert code == 0, err
        runs.append(run)
    return runs[0], runs[1]


def test_a_ros2_mcap_replay_is_byte_identical_across_processes(logs: dict[str, faults.SimLog],
                                                                tmp_path: Path) -> None:
    a, b = _replay_twice(logs["ros2-mcap"].path, tmp_path)
    for name in SAME:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert sorted(p.name for p in (a / "points").iterdir()) == sorted(p.name for p in (b / "points").iterdir())
    for p in (a / "points").iterdir():
        assert p.read_bytes() == (b / "points" / p.name).read_bytes(), p.name


def test_a_salvaged_log_replays_byte_identically(logs: dict[str, faults.SimLog], tmp_path: Path) -> None:
    src = logs["ros1"].path
    chunks = [r for r in faults.records_of(src) if r.kind == "chunk"]
    cut = faults.write_truncated(src, tmp_path / "cut.bag", chunks[1].middle)
    a, b = _replay_twice(cut, tmp_path)
    for name in SAME:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert "log_warning" in (a / "events.jsonl").read_text()
