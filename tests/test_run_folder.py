"""The RUN folder: written atomically, read back, other layout versions refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pbrcli import RUN_FORMAT_VERSION
from pbrcli.config import Config, load_config
from pbrcli.errors import OutputError, RunFolderError
from pbrcli.pipeline.run_folder import RunWriter, load_run


def write_small_run(folder: Path) -> None:
    with RunWriter(folder) as w:
        w.write_config(load_config(overrides=["points.m=123"]))
        for k in range(5):
            w.poses.add(10.0 + k, np.array([k, 0.0, 5.0]), np.array([0.0, 0.0, 0.0, 1.0]))
        w.events.add({"t": 12.0, "kind": "target_created", "id": 1})
        w.events.add({"t": 11.0, "kind": "frame_skipped", "reason": "pose_gap"})  # late, still sorted
        w.events.add({"t": 12.0, "kind": "target_state", "id": 1, "from": "tracking", "to": "converging"})
        rel = w.write_points(1, np.ones((4, 3)))
        w.write_plan(1, "estimation", {"kind": "estimation", "points": np.zeros((2, 3))})
        w.finish({"seed": 0, "log": {"paths": ["/x.bag"]}, "ground_z": None},
                 [{"id": 1, "state": "converging", "points_file": rel, "kld": float("nan")}])


def test_round_trip(tmp_path: Path) -> None:
    run = tmp_path / "RUN"
    write_small_run(run)
    r = load_run(run)
    assert r.info["format_version"] == RUN_FORMAT_VERSION and r.info["seed"] == 0
    assert r.log_paths == [Path("/x.bag")]
    assert r.target(1)["state"] == "converging" and r.target(1)["kld"] is None
    ev = list(r.events())
    assert [e["t"] for e in ev] == [11.0, 12.0, 12.0]
    assert [e["kind"] for e in ev] == ["frame_skipped", "target_created", "target_state"]  # ties keep their order
    poses = r.poses()
    assert poses.shape == (5, 8) and poses.dtype == np.float64 and poses[3, 1] == 3.0 and poses[0, 0] == 10.0
    pts = r.points(1)
    assert pts.shape == (4, 3) and pts.dtype == np.float32
    assert r.config().points.m == 123
    assert json.loads((run / "plans/1/estimation.json").read_text())["points"] == [[0, 0, 0], [0, 0, 0]]
    assert not [p.name for p in run.rglob("*") if "tmp" in p.name]  # no temporary files left


def test_other_format_version_is_refused_naming_both(tmp_path: Path) -> None:
    run = tmp_path / "RUN"
    write_small_run(run)
    info = json.loads((run / "run.json").read_text())
    info["format_version"] = 99
    (run / "run.json").write_text(json.dumps(info))
    with pytest.raises(RunFolderError, match=r"format_version 99.*format_version 1"):
        load_run(run)


def test_incomplete_or_foreign_folders(tmp_path: Path) -> None:
    with pytest.raises(RunFolderError, match="not a folder"):
        load_run(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RunFolderError, match="run.json"):
        load_run(tmp_path / "empty")
    run = tmp_path / "RUN"
    write_small_run(run)
    (run / "targets.json").write_text("{not json")
    with pytest.raises(RunFolderError, match="damaged"):
        load_run(run)


def test_interrupted_replay_leaves_no_complete_run(tmp_path: Path) -> None:
    run = tmp_path / "RUN"
    with pytest.raises(KeyboardInterrupt), RunWriter(run) as w:
        w.write_config(Config())
        w.poses.add(1.0, np.zeros(3), np.array([0, 0, 0, 1.0]))
        w.events.add({"t": 1.0, "kind": "log_warning", "message": "x"})
        raise KeyboardInterrupt
    assert not (run / "run.json").exists() and not (run / "events.jsonl").exists()
    assert sorted(p.name for p in run.iterdir()) == ["config.toml"]


def test_rewriting_a_run_removes_stale_targets_and_refuses_other_folders(tmp_path: Path) -> None:
    run = tmp_path / "RUN"
    write_small_run(run)
    (run / "points" / "7.npy").write_bytes(b"stale")
    write_small_run(run)
    assert sorted(p.name for p in (run / "points").iterdir()) == ["1.npy"]
    other = tmp_path / "photos"
    other.mkdir()
    (other / "a.jpg").write_bytes(b"x")
    with pytest.raises(OutputError, match="not a RUN folder"):
        RunWriter(other)
    assert (other / "a.jpg").exists()


def test_an_interrupted_run_is_replaced_and_its_temporaries_removed(tmp_path: Path) -> None:
    run = tmp_path / "RUN"
    write_small_run(run)
    (run / "run.json").unlink()  # as a replay killed before its end leaves it
    (run / ".events.jsonl.abc.tmp-pbrmap").write_text("half")
    write_small_run(run)
    assert load_run(run).target(1)["state"] == "converging"
    assert not [p.name for p in run.iterdir() if p.name.endswith(".tmp-pbrmap")]
