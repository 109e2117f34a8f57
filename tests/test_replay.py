"""The Replay driver with the real stages on a synthetic flight (no log file), and its wiring."""

from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pbrcli.config import Config, load_config
from pbrcli.data import Detections, Image, PoseStamped
from pbrcli.pipeline.replay import ListSink, Replay, build_replay, sort_frames, target_records
from pbrcli.pipeline.run_folder import RunWriter

sys.path.insert(0, str(Path(__file__).parent))
import replay_synth as rs  # noqa: E402


def feed(rp: Replay, stream: Any) -> None:
    for kind, msg, lt in stream:
        if kind == "pose":
            rp.pose(msg, lt)
        else:
            rp.detections(msg, lt)


def run_to_folder(folder: Path, cfg: Config, flight: rs.Flight) -> list[dict[str, Any]]:
    with RunWriter(folder) as w:
        w.write_config(cfg)
        rp = build_replay(cfg, rs.camera(), rs.T_b_c(cfg), flight.det_hz, w.events, pose_sink=w.poses.add)
        feed(rp, rs.stream(flight, cfg))
        rp.finish()
        targets = target_records(rp, lambda tg: w.write_points(tg.id, tg.points))
        w.finish({"seed": cfg.seed}, targets)
    return targets


def test_replay_finds_the_rock_and_it_converges_near_the_truth() -> None:
    cfg = Config()
    sink = ListSink()
    rp = build_replay(cfg, rs.camera(), rs.T_b_c(cfg), 10.0, sink)
    feed(rp, rs.stream(rs.Flight(duration=60.0), cfg))
    counts = rp.finish()
    targets = target_records(rp, lambda tg: None)
    assert counts.frames_used == 600 and not counts.frames_skipped
    converged = [t for t in targets if t["state"] == "converged"]
    assert len(converged) == 1, [(t["id"], t["state"]) for t in targets]
    c = np.array(converged[0]["centre"])
    assert np.linalg.norm(c - rs.ROCK_CENTRE) < 0.5, c
    cyl = converged[0]["b_cylinder"]
    assert cyl is not None and np.hypot(*(np.array(cyl["centre"]) - rs.ROCK_CENTRE[:2])) < 0.5
    kinds = Counter(e["kind"] for e in sink.events)
    assert kinds["target_created"] >= 1 and kinds["target_update"] >= 6
    states = [(e["from"], e["to"]) for e in sink.events if e["kind"] == "target_state" and e["id"] == converged[0]["id"]]
    assert states[:2] == [("tracking", "converging"), ("converging", "converged")]
    ts = [e["t"] for e in sink.events]
    assert ts == sorted(ts)


def test_same_stream_config_and_seed_give_identical_files(tmp_path: Path) -> None:
    cfg = load_config(overrides=["points.m=500", "seed=7"])
    flight = rs.Flight(duration=25.0)
    run_to_folder(tmp_path / "a", cfg, flight)
    run_to_folder(tmp_path / "b", cfg, flight)
    for name in ("targets.json", "events.jsonl", "poses.npy", "config.toml", "run.json", "points/1.npy"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    other = load_config(overrides=["points.m=500", "seed=8"])
    run_to_folder(tmp_path / "c", other, flight)
    assert (tmp_path / "a/targets.json").read_bytes() != (tmp_path / "c/targets.json").read_bytes()


def test_sort_frames_from_seconds_at_the_detection_rate() -> None:
    cfg = load_config(overrides=[f"sort.t_bbox_hit_s={50 / 30}", f"sort.t_bbox_missing_s={50 / 30}"])
    assert sort_frames(cfg, 30.0) == (50, 50)  # the authors' 50 frames at ~30 Hz
    assert sort_frames(cfg, 10.0) == (17, 17)
    assert sort_frames(cfg, 0.0) == (50, 50)  # no usable rate: the authors' 30 Hz
    assert sort_frames(load_config(overrides=["sort.min_hits=3", "sort.max_age=4"]), 10.0) == (3, 4)


class FakeSort:
    """Registers a track only on its second frame; reports an unmatched coasting track too."""

    def __init__(self) -> None:
        self.calls = 0

    def step(self, boxes: np.ndarray, scores: np.ndarray | None = None) -> Any:
        from pbrcli.perception.sort import TrackedBoxes

        self.calls += 1
        n = len(boxes)
        return TrackedBoxes(ids=np.arange(1, n + 1, dtype=np.int64), boxes=boxes + 1.0,
                            detection_index=np.arange(n, dtype=np.int64), scores=np.ones(n),
                            registered=np.full(n, self.calls >= 2))


class FakePoints:
    def __init__(self) -> None:
        self.steps: list[tuple[float, np.ndarray, np.ndarray, bool]] = []
        self.ticks: list[float] = []
        self.targets: dict[int, Any] = {}

    def all_targets(self) -> list[Any]:
        return []

    def step(self, view: Any, boxes: np.ndarray, track_ids: np.ndarray, searching: bool) -> list[Any]:
        self.steps.append((view.t, boxes, track_ids, searching))
        return []

    def tick(self, t: float) -> list[Any]:
        self.ticks.append(t)
        return []


def make_fake_replay(sink: ListSink, points: FakePoints, sort: FakeSort) -> Replay:
    from pbrcli.perception.points import CameraView

    return Replay(rs.camera(), np.eye(4), sort, points, timer_hz=2.0, max_gap_s=0.5, events=sink,
                  view_factory=CameraView)


Q = np.array([0.0, 0.0, 0.0, 1.0])


def test_wiring_registered_detector_boxes_ticks_and_bad_input() -> None:
    sink, pts, srt = ListSink(), FakePoints(), FakeSort()
    rp = make_fake_replay(sink, pts, srt)
    box = np.array([[100.0, 100.0, 200.0, 200.0]])
    for k in range(11):  # poses every 0.1 s, 0 .. 1 s
        rp.pose(PoseStamped(k * 0.1, np.array([0.0, 0.0, 5.0]), Q), k * 0.1 + 0.001)
        if k in (2, 4):
            rp.detections(Detections(k * 0.1 - 0.05, box, np.ones(1)), k * 0.1 + 0.002)
    rp.pose(PoseStamped(1.1, np.array([np.nan, 0.0, 5.0]), Q), 1.1)  # NaN pose
    rp.detections(Detections(5.0, box, np.ones(1)), 3.0)  # no pose at its stamp: held, then skipped
    rp.image(Image(1.2, np.zeros((10, 10, 3), np.uint8)), 3.1)  # wrong size
    rp.other(4.0)
    counts = rp.finish()
    assert [s[0] for s in pts.steps] == pytest.approx([0.15, 0.35])
    assert len(pts.steps[0][1]) == 0  # not yet registered: nothing passed on
    assert pts.steps[1][1].tolist() == box.tolist()  # the detector's box, not SORT's filtered one
    assert pts.steps[1][2].tolist() == [1] and pts.steps[1][3] is True
    # the timer starts at the first message (0.001 s); (2.501, 3.001] holds the late detection
    assert pts.ticks == pytest.approx([1.001, 1.501, 2.001, 2.501, 3.501])
    assert counts.frames_used == 2 and dict(counts.frames_skipped) == {"after_poses": 1}
    assert counts.images_bad_size == 1 and sum(counts.bad_messages.values()) == 1
    kinds = Counter(e["kind"] for e in sink.events)
    assert kinds == {"bad_message": 2, "frame_skipped": 1}
