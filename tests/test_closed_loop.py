"""Closed-loop simulation: the replay pipeline flies the UAV, and the log replays to the same decisions."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pbrcli.cli import main
from pbrcli.config import Config
from pbrcli.data import Detections, PoseStamped
from pbrcli.geometry.camera import CameraModel
from pbrcli.io.logs import open_log
from pbrcli.io.messages import to_detections, to_pose
from pbrcli.motion.supervisor import MotionDecision, MotionState
from pbrcli.planning.plans import plan_estimation, plan_survey
from pbrcli.sim.closed_loop import DETECTION_LATENCY, _TapWriter
from pbrcli.sim.closed_loop_flight import DecisionFlight
from pbrcli.sim.flight import ESTIMATION, LAND, SEARCH, TAKEOFF, TRANSIT

T0 = 1_600_000_000.0


def _flight(cfg: Config) -> DecisionFlight:
    cam = CameraModel.from_fov(160, 120, 60.0)
    region = np.array([[-6.0, -4.0], [6.0, -4.0], [6.0, 4.0], [-6.0, 4.0]])
    survey = plan_survey(region, 6.0, cfg.motion, cam, math.radians(cfg.camera.depression_deg))
    return DecisionFlight(cfg, survey.trajectory, (0.0, -6.0), 6.0, T0)


def _run_until(fl: DecisionFlight, t: float, t_end: float, dt: float = 0.1) -> float:
    while t < t_end:
        fl.setpoint(t)
        t += dt
    return t


def test_flight_takes_off_searches_flies_a_plan_and_resumes_where_it_left_the_lawnmower() -> None:
    cfg = Config()
    fl = _flight(cfg)
    assert np.allclose(fl.setpoint(T0)[:3], [0.0, -6.0, 0.0])
    assert fl.kind == TAKEOFF
    t = _run_until(fl, T0, T0 + 40.0)
    assert fl.kind == SEARCH  # took off, hopped to the lawn-mower's start, searching
    here = fl.setpoint(t)
    assert here[2] == pytest.approx(6.0, abs=1e-6)
    tau_left = fl.current.offset + t - fl.current.t_start
    plan = plan_estimation(np.array([2.0, 1.0, 0.5]), here[:3], cfg.motion, target_id=1, uav_yaw=float(here[3]),
                           t_start=t)
    fl.decide(MotionDecision(t, MotionState.SEARCH, MotionState.ESTIMATION, 1, "target converging", plan=plan), t)
    assert fl.kind == ESTIMATION
    assert fl.search_tau == pytest.approx(tau_left)
    p, _, _, yaw = plan.trajectory.sample(np.array([7.3]))
    assert np.allclose(fl.setpoint(t + 7.3), [*p[0], yaw[0]])
    # past the plan's end it holds the end point until the supervisor decides
    p_end, _, _, _ = plan.trajectory.sample(np.array([plan.duration]))
    assert np.allclose(fl.setpoint(t + plan.duration + 30.0)[:3], p_end[0])
    t2 = t + plan.duration + 30.0
    fl.decide(MotionDecision(t2, MotionState.ESTIMATION, MotionState.SEARCH, 1, "dropped", True), t2)
    assert fl.kind == TRANSIT
    t3 = fl.current.t_end
    fl.setpoint(t3 + 0.05)
    assert fl.kind == SEARCH
    p_left, _, _, _ = fl.survey.sample(np.array([tau_left]))
    assert np.allclose(fl.current.sample(fl.current.t_start)[:3], p_left[0], atol=1e-6)
    # the rest of the lawn-mower, then home and down
    t4 = _run_until(fl, t3, t3 + fl.survey.duration + 200.0, dt=0.5)
    assert fl.finished
    assert np.allclose(fl.setpoint(t4)[:3], [0.0, -6.0, 0.0], atol=1e-6)
    kinds = [r["kind"] for r in fl.records(t4)]
    assert kinds[:4] == [TAKEOFF, TRANSIT, SEARCH, ESTIMATION] and LAND in kinds
    assert all(r["t_end"] >= r["t_start"] for r in fl.records(t4))


def _leave_and_resume(fl: DecisionFlight, t: float, away: float = 30.0) -> tuple[float, float]:
    """Leave the lawn-mower at ``t`` for a hover of ``away`` s, resume; return (tau left, tau resumed at)."""
    here = fl.setpoint(t)
    fl.decide(MotionDecision(t, MotionState.SEARCH, MotionState.ESTIMATION, 1, "target converging"), t)
    left = fl.search_tau
    fl.setpoint(t + away)
    fl.decide(MotionDecision(t + away, MotionState.ESTIMATION, MotionState.SEARCH, 1, "dropped", True), t + away)
    assert fl.kind == TRANSIT and np.linalg.norm(fl.current.sample(fl.current.t_start)[:3] - here[:3]) < 1e-6
    return left, fl.search_tau


def test_search_resumes_the_rewind_back_along_its_line_never_before_the_line_nor_the_last_resume() -> None:
    cfg = Config()
    cam = CameraModel.from_fov(160, 120, 60.0)
    region = np.array([[-30.0, -4.0], [30.0, -4.0], [30.0, 4.0], [-30.0, 4.0]])
    survey = plan_survey(region, 6.0, cfg.motion, cam, math.radians(cfg.camera.depression_deg), spacing=4.0)
    fl = DecisionFlight(cfg, survey.trajectory, (-30.0, -8.0), 6.0, T0, rewind=10.0)
    t = _run_until(fl, T0, T0 + 30.0)
    while fl.kind != SEARCH:
        t = _run_until(fl, t, t + 1.0)
    p = lambda tau: survey.trajectory.sample(np.array([tau]))[0][0]  # noqa: E731
    start = p(0.0)  # the first line's start (-30, -2)
    assert np.allclose(start, [-30.0, -2.0, 6.0])
    t = _run_until(fl, t, t + 40.0)
    tau_a, resumed_a = _leave_and_resume(fl, t)
    # 10 m back along the line (on it: same y, x 10 m smaller), heading unchanged.
    assert np.allclose(p(tau_a) - p(resumed_a), [10.0, 0.0, 0.0], atol=1e-6)
    # Back on the lawn-mower after the hop; 5 s later a second interruption, 5 m past the first resume:
    # the rewind stops at the first resume point (the search always progresses).
    t = fl.current.t_end
    fl.setpoint(t + 1e-6)
    assert fl.kind == SEARCH
    t = _run_until(fl, t, t + 5.0)
    tau_b, resumed_b = _leave_and_resume(fl, t)
    assert resumed_b == pytest.approx(resumed_a) and tau_b > tau_a - 10.0
    # Interrupted 3 m into the line after a restart: never before the line's start.
    fl2 = DecisionFlight(cfg, survey.trajectory, (-30.0, -8.0), 6.0, T0, rewind=10.0)
    t = _run_until(fl2, T0, T0 + 30.0)
    while fl2.kind != SEARCH:
        t = _run_until(fl2, t, t + 0.1)
    while np.linalg.norm(fl2.setpoint(t)[:3] - start) < 3.0:
        t += 0.1
    _, resumed = _leave_and_resume(fl2, t)
    assert np.allclose(p(resumed), start, atol=1e-6)
    # rewind 0: exactly where it was left, as before.
    fl3 = DecisionFlight(cfg, survey.trajectory, (-30.0, -8.0), 6.0, T0)
    t = _run_until(fl3, T0, T0 + 80.0)
    left, resumed = _leave_and_resume(fl3, t)
    assert resumed == left


def test_the_pipeline_is_fed_exactly_what_a_reader_reads_back(tmp_path: Path) -> None:
    fed: list[tuple[str, float, Any]] = []

    def feed(role: str, msgtype: str, log_time: float, decoded: Any) -> None:
        conv = to_pose(decoded, msgtype) if role == "pose" else to_detections(decoded, msgtype)
        fed.append((role, log_time, conv))

    rng = np.random.default_rng(4)
    path = tmp_path / "tap.bag"
    with _TapWriter(path, "ros1", {"/pose": "pose", "/det": "detections"}, feed) as w:
        for i in range(20):
            t = T0 + i / 30.0 + 1e-10 * i  # stamps that do not sit on nanoseconds
            q = rng.normal(size=4)
            w.write_pose("/pose", PoseStamped(t, rng.normal(size=3) * 10, q / np.linalg.norm(q), "map"))
            if i % 3 == 0:
                boxes = np.sort(rng.uniform(0, 150, size=(2, 2, 2)), axis=1).transpose(0, 2, 1).reshape(2, 4)
                boxes = boxes[:, [0, 2, 1, 3]]
                w.write_detections("/det", Detections(t, boxes, np.array([0.9, 0.6]), ("pbr", "pbr"), "cam"))
    read: list[tuple[str, float, Any]] = []
    with open_log(path) as log:
        for m in log.messages(["/pose", "/det"]):
            role = "pose" if m.topic == "/pose" else "detections"
            dec = m.decode()
            read.append((role, m.log_time, to_pose(dec, m.msgtype) if role == "pose" else to_detections(dec, m.msgtype)))
    assert [(r, t) for r, t, _ in fed] == [(r, t) for r, t, _ in read]  # same order, same log times
    for (role, _, a), (_, _, b) in zip(fed, read, strict=True):
        assert a.t == b.t
        if role == "pose":
            assert np.array_equal(a.position, b.position) and np.array_equal(a.orientation, b.orientation)
        else:
            assert np.array_equal(a.boxes, b.boxes) and np.array_equal(a.scores, b.scores)
    det_lt = [(t, c.t) for r, t, c in fed if r == "detections"]
    assert all(lt == pytest.approx(st + DETECTION_LATENCY, abs=2e-9) for lt, st in det_lt)


# ---------------------------------------------------------------------------------------------
# The one-PBR Granite Dells world at its own 320 x 240 camera, worst-case detector.
# (At 160 x 120 the 5 px edge margin is twice the angle: the rock's top leaves the usable image on
# the estimation circle and the target is dropped as missing, so the shipped scenario is used.)


@pytest.fixture(scope="module")
def closed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("closed")
    log = root / "gd.bag"
    main(["simulate", "granite_dells", "-o", str(log), "--closed-loop", "--precision", "0.887", "--recall",
          "0.783", "-q"])
    main(["replay", str(log), "-o", str(root / "RUN"), "--no-recording", "-q"])
    truth = json.loads((root / "gd.truth.json").read_text())
    return {"root": root, "log": log, "truth": truth}


def _lines(path: Path, kinds: tuple[str, ...]) -> list[dict[str, Any]]:
    out = []
    for line in path.read_text().splitlines():
        ev = json.loads(line)
        if ev.get("kind") in kinds:
            out.append(ev)
    return out


@pytest.mark.slow
def test_closed_loop_maps_the_pbr_with_the_worst_case_detector(closed: dict[str, Any]) -> None:
    truth = closed["truth"]
    det = truth["detector"]
    assert abs(det["precision"] - 0.887) < 0.03 and abs(det["recall"] - 0.783) < 0.03
    cl = truth["closed_loop"]
    assert cl["landed"] and cl["final_state"] == "search"
    assert len(cl["mapped_targets"]) == 1
    targets = json.loads((closed["root"] / "RUN" / "targets.json").read_text())
    targets = targets["targets"] if isinstance(targets, dict) else targets
    mapped = [t for t in targets if t["id"] in cl["mapped_targets"]]
    pbr = np.array(truth["pbrs"][0]["centre"])
    assert np.linalg.norm(np.array(mapped[0]["centre"])[:2] - pbr[:2]) < 1.0
    kinds = [s["kind"] for s in truth["flight"]]
    assert "estimation" in kinds and "mapping" in kinds and kinds[-2:] == ["land", "hover"]


@pytest.mark.slow
def test_replay_of_the_closed_loop_log_gives_the_same_decisions_at_the_same_times(closed: dict[str, Any]) -> None:
    root = closed["root"]
    decided = _lines(root / "gd.decisions.jsonl", ("motion",))
    replayed = _lines(root / "RUN" / "events.jsonl", ("motion",))
    # the authors' circles, then the base circle over the ground the rangefinder measured under them
    assert [d["to"] for d in decided] == ["estimation", "mapping", "mapping", "search"]
    assert "base circle over the ground z = " in decided[2]["reason"]
    assert replayed == decided  # kinds, targets, reasons and log times to the stamp
    run = json.loads((root / "RUN" / "run.json").read_text())
    assert run["motion"]["mapped"] == closed["truth"]["closed_loop"]["mapped_targets"]


def _sort_gaps(hits: np.ndarray, min_hits: int = 3, missing: int = 10) -> int:
    """How often a rock found with ``hits`` (per frame) goes ``missing`` frames without a SORT output."""
    streak, gap, losses = 0, 0, 0
    for hit in hits:
        streak = streak + 1 if hit else 0
        gap = 0 if streak >= min_hits else gap + 1
        losses += gap == missing
    return losses


def test_per_pbr_recall_never_starves_one_of_two_rocks_in_view() -> None:
    from pbrcli.sim.detector import DetectorModel, iou, score_detections
    from pbrcli.sim.detector_per_pbr import PerPbrDetectorModel

    truth = [np.array([100.0, 100.0, 140.0, 140.0]), np.array([300.0, 200.0, 330.0, 240.0])]
    shared = DetectorModel(0.887, 0.783, np.random.default_rng(2))
    per_pbr = PerPbrDetectorModel(0.887, 0.783, np.random.default_rng(2))
    found: dict[str, list[list[bool]]] = {"shared": [], "per_pbr": []}
    scored = []
    for _ in range(3000):
        for name, det in (("shared", shared.step(0.0, truth, [], 640, 480)),
                          ("per_pbr", per_pbr.step_ids(0.0, truth, [3, 5], [], 640, 480))):
            found[name].append([bool(len(det.boxes)) and float(iou(b, det.boxes).max()) > 0.5 for b in truth])
            if name == "per_pbr":
                scored.append((det.boxes, np.asarray(truth)))
    shared_losses = sum(_sort_gaps(np.array(found["shared"])[:, k]) for k in range(2))
    per_pbr_losses = sum(_sort_gaps(np.array(found["per_pbr"])[:, k]) for k in range(2))
    assert shared_losses > 10  # the shared credit aliases (about 10 per rock per 100 s)
    assert per_pbr_losses == 0
    precision, recall, *_ = score_detections(scored)
    assert abs(precision - 0.887) < 0.01 and abs(recall - 0.783) < 0.01
    per_rock = np.array(found["per_pbr"]).mean(axis=0)
    assert np.all(np.abs(per_rock - 0.783) < 0.01)


TINY = """
name = "tiny-closed"
seed = 3
[area]
min = [-5.0, -4.0]
max = [5.0, 4.0]
margin = 5.0
resolution = 0.3
[camera]
width = 160
height = 120
rate_hz = 2.0
estimation_rate_hz = 0.5
search_rate_hz = 0.25
[flight]
altitude = 6.0
[[pbr]]
position = [1.0, 0.5]
size = 1.0
pedestal_height = 0.5
"""


def test_same_scenario_and_seed_give_the_same_closed_loop_log(tmp_path: Path) -> None:
    from pbrcli.sim.closed_loop import simulate_closed_loop
    from pbrcli.sim.scenario import parse_scenario

    sc = parse_scenario(TINY, tmp_path / "tiny.toml")
    out = []
    for run in ("a", "b"):
        (tmp_path / run).mkdir()
        out.append(simulate_closed_loop(sc, Config(), tmp_path / run / "t.bag"))
    a, b = out
    assert a.log.read_bytes() == b.log.read_bytes()
    assert a.truth.read_bytes() == b.truth.read_bytes()
    assert a.decisions_path.read_bytes() == b.decisions_path.read_bytes()
    truth = json.loads(a.truth.read_text())
    assert truth["closed_loop"]["landed"] and truth["flight"][0]["kind"] == TAKEOFF
    # the logged poses follow the flown setpoints; the true ones are off by the estimator's walk
    true = np.load(a.truth.with_name("t.truth.poses.npy"))
    with open_log(a.log) as log:
        logged = np.array([to_pose(m.decode(), m.msgtype).position
                           for m in log.messages(["/mavros/local_position/pose"])])
    assert len(logged) == len(true)
    off = np.linalg.norm(logged - true[:, 1:4], axis=1)
    assert 0.01 < off.mean() < 1.5


@pytest.mark.slow
def test_a_ros2_mcap_closed_loop_log_replays_to_the_same_decisions(tmp_path: Path) -> None:
    # CDR round trip and vision_msgs boxes (float centre and size, not darknet's integer corners)
    log = tmp_path / "gd"
    main(["simulate", "granite_dells", "-o", str(log), "--format", "ros2-mcap", "--closed-loop", "-q"])
    main(["replay", str(log), "-o", str(tmp_path / "RUN"), "--no-recording", "-q"])
    decided = _lines(tmp_path / "gd.decisions.jsonl", ("motion",))
    assert [d["to"] for d in decided] == ["estimation", "mapping", "mapping", "search"]
    assert _lines(tmp_path / "RUN" / "events.jsonl", ("motion",)) == decided
