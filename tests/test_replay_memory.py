"""Replay memory: deregistered targets hand over their points once and then hold none."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from pbrcli.config import Config
from pbrcli.data import Detections
from pbrcli.pipeline.replay import ListSink, build_replay

sys.path.insert(0, str(Path(__file__).parent))
import replay_synth as rs  # noqa: E402


def test_deregistered_targets_are_saved_once_then_release_their_points() -> None:
    cfg = Config()
    saved: dict[int, np.ndarray] = {}

    def save(tg: Any) -> None:
        assert tg.id not in saved, "a target handed over twice"
        assert tg.state.value == "deregistered"
        saved[tg.id] = np.array(tg.points)

    flight = rs.Flight(duration=40.0)
    rp = build_replay(cfg, rs.camera(), rs.T_b_c(cfg), flight.det_hz, ListSink(), motion=False,
                      on_deregistered=save)
    for kind, msg, lt in rs.stream(flight):
        if kind == "pose":
            rp.pose(msg, lt)
            continue
        assert isinstance(msg, Detections)
        if 5.0 <= msg.t - 100.0 < 8.0:  # a false positive for 3 s, far from the rock's box, then gone
            fp = np.array([[40.0, 300.0, 90.0, 350.0]])
            msg = Detections(msg.t, np.vstack([msg.boxes, fp]), np.full(len(msg.boxes) + 1, 0.9),
                             ("pbr",) * (len(msg.boxes) + 1))
        rp.detections(msg, lt)
    rp.finish()
    history = rp.points.history  # type: ignore[attr-defined]
    assert history and sorted(saved) == sorted(tg.id for tg in history)
    for tg in history:
        assert saved[tg.id].shape == (cfg.points.m, 3) and np.all(np.isfinite(saved[tg.id]))
        assert tg.points.shape == (0, 3)  # released
        rec = tg.to_record()
        assert rec["n_points"] == cfg.points.m and rec["state"] == "deregistered"
        # the statistics in targets.json are those of the saved cloud
        np.testing.assert_allclose(rec["centre"], saved[tg.id].mean(axis=0), rtol=0, atol=1e-9)
    # live targets keep their clouds
    assert all(tg.points.shape == (cfg.points.m, 3) for tg in rp.points.targets.values())


def test_observation_log_reads_back_what_was_appended() -> None:
    from pbrcli.perception.targets import ObservationLog

    log = ObservationLog()
    rows = [(100.0 + 0.1 * k, (1.5 * k, 2.0, 3.25 + k, 4.0), k % 3) for k in range(7)]
    for row in rows:
        log.append(row)
    assert len(log) == 7 and list(log) == rows
    assert log[-1] == rows[-1] and log[0] == rows[0] and log[3] == rows[3]
    try:
        log[7]
    except IndexError:
        pass
    else:
        raise AssertionError("index 7 of 7 observations must raise IndexError")


def test_targets_json_streamed_is_byte_identical_to_one_dump(tmp_path: Path) -> None:
    from pbrcli import RUN_FORMAT_VERSION
    from pbrcli.io.atomic import write_json
    from pbrcli.pipeline.run_folder import jsonable, write_targets_json

    records: list[dict[str, Any]] = [
        {"id": 1, "state": "converged", "centre": np.array([1.0, 2.5, -3.0]), "kld": float("nan"),
         "observations": [{"t": 1.5, "box": (1.0, 2.0, 3.0, 4.0), "track_id": 3}], "b_cylinder": None,
         "note": "line\nbreak \"quoted\" é", "nested": {"z": [], "a": {}}},
        {"id": 2, "state": "deregistered", "centre": [0.1, 0.2, 0.3], "observations": [], "n": np.int64(7)},
    ]
    for targets in (records, records[:1], []):
        write_targets_json(tmp_path / "streamed.json", targets)
        write_json(tmp_path / "whole.json", {"format_version": RUN_FORMAT_VERSION, "targets": jsonable(targets)})
        assert (tmp_path / "streamed.json").read_bytes() == (tmp_path / "whole.json").read_bytes()
