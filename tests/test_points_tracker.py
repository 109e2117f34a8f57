"""PointsTracker on small hand-made scenes: a camera flying around known rock points."""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import numpy as np
import pytest

import pbrcli.perception.particles as particles
from pbrcli.config import PointsConfig
from pbrcli.geometry.camera import CameraModel
from pbrcli.perception.events import TargetEvent
from pbrcli.perception.points import CameraView, PointsTracker, relative_yaw
from pbrcli.perception.targets import TargetState

CAM = CameraModel.from_fov(640, 480, 60.0)
ROCK = np.array([5.0, 3.0, 1.0])
RADIUS = 0.6  # apparent radius of the rock (m), sets its box


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera optical frame -> world for a camera at ``eye`` looking at ``target`` (world z up, image y down)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


def box_of(T_w_c: np.ndarray, point: np.ndarray, radius: float = RADIUS, cam: CameraModel = CAM) -> np.ndarray:
    """The square box (1, 4) of a ball of ``radius`` around ``point`` seen from ``T_w_c``."""
    p = (point - T_w_c[:3, 3]) @ T_w_c[:3, :3]
    u, v = cam.fx * p[0] / p[2] + cam.cx, cam.fy * p[1] / p[2] + cam.cy
    h = cam.fx * radius / p[2]
    return np.array([[u - h, v - h, u + h, v + h]])


def circle_pose(k: int, centre: np.ndarray = ROCK, step: float = 0.3) -> np.ndarray:
    """Camera k of a circle of radius 10 m, 9 m above ``centre``, looking at it (each step ~3 m apart)."""
    a = step * k
    return look_at(centre + np.array([10 * math.cos(a), 10 * math.sin(a), 9.0]), centre)


def kinds(events: list[TargetEvent]) -> list[str]:
    return [e.kind for e in events]


def fly_circle(tracker: PointsTracker, n: int, t0: float = 0.0) -> list[TargetEvent]:
    events: list[TargetEvent] = []
    for k in range(n):
        T = circle_pose(k)
        events += tracker.step(CameraView(t0 + k, T, CAM, 0.0), box_of(T, ROCK), [7], searching=True)
    return events


def test_cloud_converges_around_the_rock_and_the_states_follow() -> None:
    cfg = PointsConfig()
    tracker = PointsTracker(cfg, np.random.default_rng(0))
    events = fly_circle(tracker, 40)
    assert list(tracker.targets) == [1]  # one rock, one target, never regenerated
    target = tracker.targets[1]
    assert target.state == TargetState.CONVERGED
    assert [s for _, s in target.states] == [TargetState.TRACKING, TargetState.CONVERGING, TargetState.CONVERGED]
    assert np.linalg.norm(target.centre - ROCK) < 0.2
    assert np.all(np.sqrt(np.diag(target.covariance)) < RADIUS)
    updates = [e for e in events if e.kind == "target_update"]
    entropies = [e.data["entropy"] for e in updates]
    assert entropies[-1] < entropies[0] - 1.0
    # converging: the first update with at least min_updates updates and h < h_c
    first = next(e for e in updates if e.data["n_updates"] >= cfg.min_updates_for_state_change
                 and e.data["entropy"] < cfg.h_c)
    state_events = [e for e in events if e.kind == "target_state"]
    assert state_events[0].data == {"from": "tracking", "to": "converging"} and state_events[0].t == first.t
    # converged: the first update after that which ends n_kld consecutive small KLDs
    after = [e for e in updates if e.t > first.t]
    streak, converged_t = 0, None
    for e in after:
        streak = streak + 1 if e.data["kld"] < cfg.kld_threshold else 0
        if streak >= cfg.n_kld:
            converged_t = e.t
            break
    assert state_events[1].data == {"from": "converging", "to": "converged"} and state_events[1].t == converged_t
    # frozen once converged: later associations do not update
    assert all(e.t <= converged_t for e in updates)


def test_no_state_change_before_the_grace_updates() -> None:
    cfg = dataclasses.replace(PointsConfig(), h_c=50.0, min_updates_for_state_change=4)
    tracker = PointsTracker(cfg, np.random.default_rng(0))
    events = fly_circle(tracker, 8)
    conv = next(e for e in events if e.kind == "target_state")
    last_update = [e for e in events if e.kind == "target_update" and e.t <= conv.t][-1]
    assert last_update.data["n_updates"] == 4


def test_association_picks_the_right_target_among_two() -> None:
    rocks = [np.array([3.0, 0.0, 0.5]), np.array([7.0, 2.0, 0.5])]
    centre = np.array([5.0, 1.0, 0.5])
    cfg = dataclasses.replace(PointsConfig(), m=500)
    tracker = PointsTracker(cfg, np.random.default_rng(1))
    T0 = look_at(centre + [0.0, -12.0, 10.0], centre)
    ev = tracker.step(CameraView(0.0, T0, CAM), np.vstack([box_of(T0, r) for r in rocks]), [11, 22], True)
    assert kinds(ev) == ["target_created", "target_created"]
    by_track = {e.data["track_id"]: e.target_id for e in ev}
    for k in range(1, 6):
        T = look_at(centre + [2.0 * k, -12.0, 10.0], centre)
        # boxes in the other order, with fresh track ids: only the points decide
        ev = tracker.step(CameraView(float(k), T, CAM), np.vstack([box_of(T, r) for r in rocks[::-1]]), [99, 98], True)
        assoc = {e.data["track_id"]: e.target_id for e in ev if e.kind == "target_associated"}
        assert assoc == {99: by_track[22], 98: by_track[11]}
        assert "target_created" not in kinds(ev)


def test_a_box_without_enough_points_makes_a_new_target_only_when_searching() -> None:
    cfg = dataclasses.replace(PointsConfig(), m=1000)
    tracker = PointsTracker(cfg, np.random.default_rng(2))
    T = look_at(np.array([0.0, -10.0, 8.0]), ROCK)
    tracker.step(CameraView(0.0, T, CAM), box_of(T, ROCK, 1.5), [1], True)
    target = tracker.targets[1]
    # a box over one corner of the target's cloud: some points inside, fewer than N_pts
    b = box_of(T, ROCK, 1.5)[0]
    corner = np.array([[b[0] - 20.0, b[1] - 20.0, b[0] + 12.0, b[1] + 12.0]])
    inside = particles.count_inside(np.linalg.inv(T), CAM, target.points, corner)[0]
    assert 0 < inside < cfg.n_pts_fraction * cfg.m
    ev = tracker.step(CameraView(1.0, T, CAM), corner, [2], searching=False)
    assert "target_associated" not in kinds(ev) and "target_created" not in kinds(ev)
    ev = tracker.step(CameraView(2.0, T, CAM), corner, [2], searching=True)
    assert kinds(ev) == ["target_created"] and list(tracker.targets) == [1, 2]
    # a box far from every cloud, not searching, but generation allowed at all times
    far = np.array([[20.0, 400.0, 60.0, 440.0]])
    always = PointsTracker(dataclasses.replace(cfg, generate_only_when_searching=False), np.random.default_rng(2))
    assert kinds(always.step(CameraView(0.0, T, CAM), far, [3], searching=False)) == ["target_created"]
    # and the box of the rock itself, seen again, is associated
    ev = tracker.step(CameraView(3.0, T, CAM), box_of(T, ROCK, 1.5), [1], searching=True)
    assert [e.target_id for e in ev if e.kind == "target_associated"] == [1]


def test_deregistration_after_exactly_t_pts_missing_iterations() -> None:
    cfg = dataclasses.replace(PointsConfig(), m=200, t_pts_missing=5)
    tracker = PointsTracker(cfg, np.random.default_rng(3))
    T = circle_pose(0)
    tracker.step(CameraView(0.0, T, CAM), box_of(T, ROCK), [1], True)
    # ticks and detection messages without its box both count
    for i in range(1, cfg.t_pts_missing):
        ev = tracker.tick(float(i)) if i % 2 else tracker.step(CameraView(float(i), T, CAM), np.empty((0, 4)), [], True)
        assert ev == [] and tracker.targets[1].iterations_since_update == i
    ev = tracker.tick(float(cfg.t_pts_missing))
    assert kinds(ev) == ["target_state", "target_deregistered"]
    assert ev[1].data == {"reason": "missing"} and ev[0].data == {"from": "tracking", "to": "deregistered"}
    assert tracker.targets == {} and [t.id for t in tracker.history] == [1]
    assert tracker.history[0].state == TargetState.DEREGISTERED


def test_being_seen_resets_the_missing_count() -> None:
    cfg = dataclasses.replace(PointsConfig(), m=300, t_pts_missing=3)
    tracker = PointsTracker(cfg, np.random.default_rng(3))
    T = circle_pose(0)
    view = CameraView(0.0, T, CAM)
    tracker.step(view, box_of(T, ROCK), [1], True)
    for i in range(10):
        tracker.tick(2.0 * i + 1)
        tracker.tick(2.0 * i + 1.5)
        tracker.step(dataclasses.replace(view, t=2.0 * i + 2), box_of(T, ROCK), [1], True)
    assert 1 in tracker.targets and tracker.targets[1].iterations_since_update == 0


def test_converged_and_mapped_targets_are_never_deregistered_for_missing() -> None:
    tracker = PointsTracker(PointsConfig(), np.random.default_rng(0))
    fly_circle(tracker, 40)
    assert tracker.targets[1].state == TargetState.CONVERGED
    for i in range(30):
        assert tracker.tick(100.0 + i) == []
    ev = tracker.mark_mapped(1, tracker.targets[1].points[::10], 200.0)
    assert ev[0].data == {"from": "converged", "to": "mapped"}
    for i in range(30):
        assert tracker.tick(300.0 + i) == []
    assert tracker.targets[1].state.value == "mapped"


def test_zero_weights_are_a_miss(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = dataclasses.replace(PointsConfig(), m=300, t_pts_missing=3)
    tracker = PointsTracker(cfg, np.random.default_rng(4))
    T0 = circle_pose(0)
    tracker.step(CameraView(0.0, T0, CAM), box_of(T0, ROCK), [1], True)

    def zeros(d: np.ndarray, *args: Any) -> np.ndarray:
        return np.zeros(d.shape[1])

    monkeypatch.setattr(particles, "mixture_weights", zeros)
    before = tracker.targets[1].points.copy()
    for k in range(1, 3):
        T = circle_pose(k, step=0.17)  # 1.7 m apart: every view is a keyframe
        ev = tracker.step(CameraView(float(k), T, CAM), box_of(T, ROCK), [1], True)
        assert kinds(ev) == ["target_associated", "target_miss"] and ev[1].data == {"reason": "zero_weights"}
        assert tracker.targets[1].iterations_since_update == k and tracker.targets[1].n_updates == 0
    np.testing.assert_array_equal(tracker.targets[1].points, before)
    T = circle_pose(3, step=0.17)
    ev = tracker.step(CameraView(3.0, T, CAM), box_of(T, ROCK), [1], True)
    assert kinds(ev) == ["target_associated", "target_miss", "target_state", "target_deregistered"]


def test_edge_check() -> None:
    tracker = PointsTracker(dataclasses.replace(PointsConfig(), m=100), np.random.default_rng(5))
    T = circle_pose(0)
    near = np.array([[4.0, 100.0, 60.0, 160.0], [300.0, 200.0, 360.0, 475.0]])
    assert tracker.step(CameraView(0.0, T, CAM), near, [1, 2], True) == []
    assert tracker.dropped_boxes["near_edge"] == 2
    bad = np.array([[300.0, 200.0, 290.0, 260.0], [np.nan, 1.0, 2.0, 3.0]])
    assert tracker.step(CameraView(1.0, T, CAM), bad, [3, 4], True) == []
    assert tracker.dropped_boxes["invalid"] == 2
    ok = np.array([[5.0, 100.0, 60.0, 160.0]])
    assert kinds(tracker.step(CameraView(2.0, T, CAM), ok, [1], True)) == ["target_created"]


def test_same_seed_same_result_other_seed_other_result() -> None:
    def run(seed: int) -> tuple[np.ndarray, list[dict[str, Any]]]:
        tracker = PointsTracker(dataclasses.replace(PointsConfig(), m=500), np.random.default_rng(seed))
        ev = fly_circle(tracker, 12)
        return tracker.targets[1].points, [e.to_json_dict() for e in ev]

    a, ea = run(7)
    b, eb = run(7)
    c, _ = run(8)
    np.testing.assert_array_equal(a, b)
    assert ea == eb
    assert not np.allclose(a, c)


def test_keyframes_need_translation_or_yaw() -> None:
    cfg = dataclasses.replace(PointsConfig(), m=500, keyframe_translation=1.5)  # the authors' 1.5 m
    wide = CameraModel.from_fov(640, 480, 100.0)  # the rock stays in view through the turns
    tracker = PointsTracker(cfg, np.random.default_rng(6))
    eye = np.array([0.0, -10.0, 8.0])
    T0 = look_at(eye, ROCK)
    tracker.step(CameraView(0.0, T0, wide), box_of(T0, ROCK, cam=wide), [1], True)

    def n_updates_after(T: np.ndarray, t: float) -> int:
        tracker.step(CameraView(t, T, wide), box_of(T, ROCK, cam=wide), [1], True)
        return tracker.targets[1].n_updates

    def turned(T: np.ndarray, deg: float) -> np.ndarray:
        c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        out = T.copy()
        out[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ T[:3, :3]
        return out

    assert n_updates_after(T0, 1.0) == 0  # the creation view is the first keyframe
    assert n_updates_after(look_at(eye + [1.4, 0.0, 0.0], ROCK), 2.0) == 0
    T3 = look_at(eye + [1.6, 0.0, 0.0], ROCK)
    assert n_updates_after(T3, 3.0) == 1
    assert relative_yaw(T3, turned(T3, 20.0)) == pytest.approx(math.radians(20))
    assert n_updates_after(turned(T3, 20.0), 4.0) == 1
    # 45 deg from the last view, but only 25 deg from the keyframe T3
    assert n_updates_after(turned(T3, -25.0), 5.0) == 1
    assert n_updates_after(turned(T3, -31.0), 6.0) == 2


def test_duplicates_of_a_mapped_target_are_not_mapped_again() -> None:
    tracker = PointsTracker(PointsConfig(), np.random.default_rng(0))
    T = circle_pose(0)
    tracker.step(CameraView(-1.0, T, CAM), np.array([[40.0, 40.0, 80.0, 80.0]]), [1], True)
    # a mapped target centred on the rock whose points never project into the rock's box
    clusters = np.vstack([ROCK + [50.0, 0.0, 0.0] + 0.1 * np.eye(3), ROCK - [50.0, 0.0, 0.0] - 0.1 * np.eye(3)])
    tracker.mark_mapped(1, clusters, -0.5)
    assert np.linalg.norm(tracker.targets[1].centre - ROCK) < 1e-9
    events = fly_circle(tracker, 40)
    dup = [e for e in events if e.kind == "target_duplicate"]
    # every new target born of the rock's box ends as a duplicate of the mapped one
    assert dup and dup[0].target_id == 2 and all(e.data["of"] == 1 for e in dup)
    i = kinds(events).index("target_duplicate")
    assert events[i - 1].data == {"from": "converging", "to": "converged"}
    assert kinds(events)[i + 1:i + 3] == ["target_state", "target_deregistered"]
    assert events[i + 2].data == {"reason": "duplicate"}
    assert 2 not in tracker.targets and tracker.history[-1].duplicate_of == 1


def test_mapping_a_target_makes_a_converged_neighbour_a_duplicate() -> None:
    tracker = PointsTracker(PointsConfig(), np.random.default_rng(0))
    fly_circle(tracker, 40)
    assert tracker.targets[1].state == TargetState.CONVERGED
    T = circle_pose(0)
    tracker.step(CameraView(50.0, T, CAM), np.array([[40.0, 40.0, 80.0, 80.0]]), [2], True)
    ev = tracker.mark_mapped(2, ROCK + np.array([[0.3, 0, 0], [0.5, 0.1, 0], [0.4, -0.1, 0.2]]), 60.0)
    assert kinds(ev) == ["target_state", "target_duplicate", "target_state", "target_deregistered"]
    assert ev[1].target_id == 1 and ev[1].data["of"] == 2


def test_a_box_on_a_mapped_target_ends_there() -> None:
    tracker = PointsTracker(PointsConfig(), np.random.default_rng(0))
    fly_circle(tracker, 40)
    tracker.mark_mapped(1, tracker.targets[1].points[::4], 50.0)
    mapped_points = tracker.targets[1].points.copy()
    T = circle_pose(20)
    ev = tracker.step(CameraView(51.0, T, CAM), box_of(T, ROCK), [5], True)
    assert kinds(ev) == ["target_associated"] and ev[0].target_id == 1
    np.testing.assert_array_equal(tracker.targets[1].points, mapped_points)
    assert tracker.targets[1].observations[-1] == (51.0, tuple(float(v) for v in box_of(T, ROCK)[0]), 5)


def test_drop_and_records_are_json_ready() -> None:
    tracker = PointsTracker(dataclasses.replace(PointsConfig(), m=300), np.random.default_rng(9))
    events = fly_circle(tracker, 3)
    events += tracker.drop(1, 3.0, "unverified")
    assert kinds(events)[-2:] == ["target_state", "target_deregistered"]
    assert events[-1].data == {"reason": "unverified"}
    assert tracker.drop(1, 4.0, "again") == []
    with pytest.raises(KeyError):
        tracker.drop(42, 4.0, "unknown")
    text = json.dumps([e.to_json_dict() for e in events], allow_nan=False)
    assert '"kind": "target_created"' in text
    record = tracker.all_targets()[0].to_record()
    json.dumps(record, allow_nan=False)
    assert record["state"] == "deregistered" and record["n_updates"] == 2
    assert [s["state"] for s in record["states"]] == ["tracking", "deregistered"]
    assert len(record["observations"]) == 3


def test_generation_depth_range_from_the_ground_or_the_configuration() -> None:
    cfg = dataclasses.replace(PointsConfig(), m=400, depth_min=1.0, depth_max=60.0)
    T = circle_pose(0)  # 9 m above the rock, which stands 1 m above the ground at z = 0
    box = box_of(T, ROCK)

    def created(cfg: PointsConfig, ground_z: float | None) -> tuple[TargetEvent, np.ndarray]:
        tracker = PointsTracker(cfg, np.random.default_rng(0))
        ev = tracker.step(CameraView(0.0, T, CAM, ground_z), box, [1], True)
        pts = tracker.targets[1].points
        return ev[0], (pts - T[:3, 3]) @ T[:3, :3][:, 2]

    ev, depth = created(cfg, 0.0)
    assert ev.data["depth_from_ground"]
    # the enlarged box's rays cross the slab between rock_height_max above and ground_tolerance below
    assert 1.0 < ev.data["d_min"] < ev.data["d_max"] < 60.0
    true_depth = float((ROCK - T[:3, 3]) @ T[:3, 2])
    assert ev.data["d_min"] < true_depth < ev.data["d_max"]
    assert ev.data["d_max"] - ev.data["d_min"] < 20.0
    assert depth.min() >= ev.data["d_min"] - 1e-9 and depth.max() <= ev.data["d_max"] + 1e-9
    for ev, depth in (created(cfg, None), created(dataclasses.replace(cfg, depth_from_altitude=False), 0.0)):
        assert not ev.data["depth_from_ground"] and (ev.data["d_min"], ev.data["d_max"]) == (1.0, 60.0)
        assert depth.min() >= 1.0 and depth.max() <= 60.0 and depth.max() > 50.0


def test_a_straight_search_pass_with_the_authors_camera_mount() -> None:
    """15 m up, camera 60 deg below the horizon (the authors' mount), 1 m/s, boxes at 10 Hz with 2 px noise.

    The rock enters at the top of the image about 23 m away along the camera
    axis, so the depth range must reach that far (depth_max = 40 m here; the
    ground rule derives about 28 m).
    """
    from pbrcli.geometry.se3 import make_transform

    cfg = dataclasses.replace(PointsConfig(), depth_max=40.0)
    T_b_c = make_transform((0.1, 0.0, -0.01), (-0.6830127, 0.6830127, -0.1830127, 0.1830127))
    rock, r = np.array([30.0, 0.5, 1.0]), 1.0
    tracker = PointsTracker(cfg, np.random.default_rng(0))
    noise = np.random.default_rng(1)
    events: list[TargetEvent] = []
    for k in range(270):
        T_w_b = np.eye(4)
        T_w_b[:3, 3] = [0.1 * k, 0.0, 15.0]
        T = T_w_b @ T_b_c
        box = box_of(T, rock, r)[0] + noise.normal(0.0, 2.0, 4)
        inside = box[0] > 0 and box[1] > 0 and box[2] < CAM.width - 1 and box[3] < CAM.height - 1
        events += tracker.step(CameraView(0.1 * k, T, CAM, 0.0), box[None] if inside else np.empty((0, 4)),
                               [1] if inside else [], True)
    assert [e.target_id for e in events if e.kind == "target_created"] == [1]
    created = next(e for e in events if e.kind == "target_created")
    assert created.data["depth_from_ground"] and 25.0 < created.data["d_max"] < 30.0
    target = tracker.targets[1]
    assert target.state == TargetState.CONVERGING and target.n_updates >= cfg.min_updates_for_state_change
    # The cloud's centre sits about one rock radius from the rock's centre, whatever the seed: over 60
    # tracker seeds the error averaged 1.02 m with the ziggurat noise and with the Box-Muller noise alike
    # (largest seen 1.25 m and 1.17 m), so a 1.0 m bound was a coin flip on the random stream.
    assert np.linalg.norm(target.centre - rock) < 1.3


def test_a_box_glued_to_the_image_never_converges() -> None:
    """A false positive that stays at one pixel while the UAV flies on (a lens smudge) is no rock:
    parallax moves each target's cloud out of the box, so targets keep being rejected and deregistered."""
    from pbrcli.geometry.se3 import make_transform

    cfg = dataclasses.replace(PointsConfig(), m=500, depth_max=40.0)
    T_b_c = make_transform((0.1, 0.0, -0.01), (-0.6830127, 0.6830127, -0.1830127, 0.1830127))
    tracker = PointsTracker(cfg, np.random.default_rng(0))
    noise = np.random.default_rng(2)
    events: list[TargetEvent] = []
    for k in range(300):
        T_w_b = np.eye(4)
        T_w_b[:3, 3] = [0.1 * k, 0.0, 15.0]
        box = np.array([[300.0, 200.0, 340.0, 240.0]]) + noise.normal(0.0, 2.0, 4)
        events += tracker.step(CameraView(0.1 * k, T_w_b @ T_b_c, CAM, 0.0), box, [1], True)
    states = [e.data["to"] for e in events if e.kind == "target_state"]
    assert states and set(states) == {"deregistered"}
    assert all(t.state == TargetState.TRACKING for t in tracker.targets.values())
    assert kinds(events).count("target_created") >= 10


def test_mark_duplicate_deregisters_and_names_the_mapped_target() -> None:
    tracker = PointsTracker(PointsConfig(), np.random.default_rng(0))
    fly_circle(tracker, 40)
    T = circle_pose(0)
    tracker.step(CameraView(50.0, T, CAM), np.array([[40.0, 40.0, 80.0, 80.0]]), [2], True)
    ev = tracker.mark_duplicate(2, 1, 60.0)
    assert kinds(ev) == ["target_duplicate", "target_state", "target_deregistered"]
    assert ev[0].data["of"] == 1
    assert ev[0].data["distance"] == pytest.approx(
        np.linalg.norm(tracker.targets[1].centre - tracker.history[-1].centre))
    assert 2 not in tracker.targets and tracker.history[-1].duplicate_of == 1
    assert tracker.history[-1].to_record()["duplicate_of"] == 1
