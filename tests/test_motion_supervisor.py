"""The motion supervisor: transitions, priorities, FIFO, drops, and phase ends inferred from positions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pbrcli.config import MotionConfig
from pbrcli.motion.follow import follow_report
from pbrcli.motion.supervisor import MotionState, MotionSupervisor
from pbrcli.planning.bcylinder import BCylinder

S, E, M = MotionState.SEARCH, MotionState.ESTIMATION, MotionState.MAPPING
UAV = np.array([0.0, 0.0, 15.0])
CYL = BCylinder((20.0, 0.0), 0.0, 2.0, 1.0)
CENTRES = {1: [20.0, 0.0, 1.0], 2: [-30.0, 10.0, 1.0], 3: [40.0, 40.0, 1.0]}


def trans(decisions: list) -> list[tuple[MotionState, MotionState, int | None]]:
    return [(d.from_state, d.to_state, d.target_id) for d in decisions]


def test_single_target_search_estimation_mapping_search() -> None:
    sup = MotionSupervisor(MotionConfig(), end_detection="reported")
    assert sup.step(1.0, {1: "tracking"}, UAV, CENTRES) == []
    d = sup.step(2.0, {1: "converging"}, UAV, CENTRES)
    assert trans(d) == [(S, E, 1)] and d[0].t == 2.0
    assert d[0].plan is not None and d[0].plan.kind == "estimation"
    # The estimation circle puts C_e 45 deg below the horizon.
    kp = d[0].plan.keypoints[1:]
    assert np.allclose(np.hypot(kp[:, 0] - 20, kp[:, 1]), 14.0)
    d = sup.step(3.0, {1: "converged"}, UAV, CENTRES, {1: CYL})
    assert trans(d) == [(E, M, 1)]
    plan = d[0].plan
    assert plan is not None and plan.kind == "mapping" and plan.coverage is not None
    assert plan.coverage.side == 1.0
    assert sup.step(4.0, {1: "converged"}, UAV, CENTRES) == []  # mapping goes on
    d = sup.mapping_done(5.0)
    assert trans(d) == [(M, S, 1)] and sup.state is S and 1 in sup.mapped
    ev = d[0].to_event()
    assert ev == {"t": 5.0, "kind": "motion", "from": "mapping", "to": "search", "target": 1,
                  "reason": "mapping ended; no base circle: no rangefinder readings"}


def _ring(z: np.ndarray | float, radius: float = CYL.radius + MotionConfig().r_m, n: int = 72) -> np.ndarray:
    az = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return np.column_stack([CYL.centre[0] + radius * np.cos(az), CYL.centre[1] + radius * np.sin(az),
                            np.broadcast_to(z, az.shape)])


def _mapping(sup: MotionSupervisor) -> None:
    sup.step(2.0, {1: "converging"}, UAV, CENTRES)
    d = sup.step(3.0, {1: "converged"}, UAV, CENTRES, {1: CYL})
    assert trans(d) == [(E, M, 1)] and d[0].plan is not None and d[0].plan.kind == "mapping"


def test_the_base_circle_follows_the_mapping_circles_over_the_measured_ground() -> None:
    cfg = MotionConfig()
    sup = MotionSupervisor(cfg, end_detection="reported")
    _mapping(sup)
    # ground rising from -0.5 m on one side to +0.3 m on the other; the rock's top (inside r_e) is no ground
    ring = _ring(0.0)
    ring[:, 2] = -0.1 + 0.4 * (ring[:, 0] - CYL.centre[0]) / (CYL.radius + cfg.r_m)
    for p in [*ring, [20.0, 0.0, 2.0], [20.3, 0.2, 2.0]]:
        sup.observe_ground(p)
    d = sup.step(4.0, {1: "converged"}, np.array([22.5, 0.0, 6.0]), CENTRES)
    assert d == []
    d = sup.mapping_done(5.0)
    assert trans(d) == [(M, M, 1)] and sup.state is M and 1 not in sup.mapped
    base = d[0].plan
    assert base is not None and base.kind == "base" and base.n_circles == 1
    ground = sup.base_grounds[1]
    assert not isinstance(ground, str) and ground.readings == 72 and ground.coverage_deg == 360.0
    # the highest bin median (the uphill side), not the mean and not the rock's top
    assert 0.25 < ground.z <= 0.3
    circle = base.keypoints[1:]
    assert np.allclose(circle[:, 2], max(CYL.z_min + cfg.base_circle_height, ground.z + cfg.base_clearance))
    assert np.allclose(np.hypot(circle[:, 0] - 20.0, circle[:, 1]), CYL.radius + cfg.r_m)
    assert base.gimbal is not None and np.allclose(base.gimbal[1:], math.radians(cfg.base_depression_deg))
    assert "base circle over the ground z = 0.3" in d[0].reason
    d = sup.mapping_done(6.0)
    assert trans(d) == [(M, S, 1)] and 1 in sup.mapped


@pytest.mark.parametrize(("points", "why"), [
    (_ring(0.0, n=20), "20 rangefinder readings within 0.75 m of the circle (at least 30 needed)"),
    (_ring(0.0)[:36], "rangefinder readings on 180 deg of the circle (at least 270 needed)"),
    (_ring(0.0, radius=8.0), "0 rangefinder readings within 0.75 m"),
])
def test_no_base_circle_without_enough_ground_under_it(points: np.ndarray, why: str) -> None:
    sup = MotionSupervisor(MotionConfig(), end_detection="reported")
    _mapping(sup)
    for p in points:
        sup.observe_ground(p)
    d = sup.mapping_done(5.0)
    assert trans(d) == [(M, S, 1)] and why in d[0].reason and sup.base_grounds[1] == d[0].reason.split(": ", 1)[1]


def test_deregistered_during_estimation_resumes_search() -> None:
    sup = MotionSupervisor(MotionConfig())
    sup.step(1.0, {1: "converging"}, UAV, CENTRES)
    d = sup.step(2.0, {1: "deregistered"}, UAV, CENTRES)
    assert trans(d) == [(E, S, 1)] and not d[0].drop_target
    assert "deregistered" in d[0].reason


def test_full_circle_without_convergence_drops_target_from_logged_positions() -> None:
    cfg = MotionConfig()
    sup = MotionSupervisor(cfg)  # replay: ends inferred from positions
    d = sup.step(0.0, {1: "converging"}, UAV, CENTRES)
    plan = d[0].plan
    assert plan is not None
    ts = np.arange(0.0, plan.duration + 0.01, 0.25)
    pos = plan.trajectory.sample(ts)[0]
    ends = []
    for t, p in zip(ts, pos, strict=True):
        ends += [(t, x) for x in sup.step(float(t), {1: "converging"}, p, CENTRES)]
    assert len(ends) == 1
    t_end, d0 = ends[0]
    # The circle is swept (to 1 degree) only as the UAV comes to rest at its end.
    assert 0.97 * plan.duration < t_end <= plan.duration
    assert (d0.from_state, d0.to_state) == (E, S) and d0.drop_target and "unverified" in d0.reason
    # A dropped target never comes back.
    assert sup.step(plan.duration + 1, {1: "converging"}, UAV, CENTRES) == []


def test_hovering_uav_ends_estimation_by_time_budget() -> None:
    cfg = MotionConfig()
    sup = MotionSupervisor(cfg)
    plan = sup.step(0.0, {1: "converging"}, UAV, CENTRES)[0].plan
    assert plan is not None
    budget = cfg.replay_time_budget * plan.duration
    assert sup.step(budget - 1.0, {}, UAV, CENTRES) == []
    d = sup.step(budget, {}, UAV, CENTRES)
    assert trans(d) == [(E, S, 1)] and d[0].drop_target and "time budget" in d[0].reason


@pytest.mark.parametrize("cyl", [CYL, BCylinder((20.0, 0.0), 0.0, 6.0, 1.0)])
def test_mapping_ends_when_the_plan_was_flown(cyl: BCylinder) -> None:
    sup = MotionSupervisor(MotionConfig())
    sup.step(0.0, {1: "converging"}, UAV, CENTRES)
    d = sup.step(1.0, {1: "converged"}, UAV, CENTRES, {1: cyl})
    plan = d[0].plan
    assert plan is not None
    assert plan.n_circles == (1 if cyl is CYL else 3)
    ts = np.arange(0.0, plan.duration + 0.01, 0.5)
    pos = plan.trajectory.sample(ts)[0]
    ends = []
    for t, p in zip(ts, pos, strict=True):
        for dec in sup.step(1.0 + float(t), {1: "converged"}, p, CENTRES):
            ends.append((t, dec))
    assert len(ends) == 1
    t_end, dec = ends[0]
    assert (dec.from_state, dec.to_state) == (M, S)
    # Ends as the UAV arrives at the plan's end (90 % flown and within 0.5 m of the end point),
    # not when it first passes that point at the start of the (closed) last circle.
    assert 0.97 * plan.duration < t_end <= plan.duration
    assert "end reached" in dec.reason


def test_priorities_estimation_keeps_precedence_then_mapping_before_estimation() -> None:
    sup = MotionSupervisor(MotionConfig(), end_detection="reported")
    assert trans(sup.step(1.0, {1: "converging"}, UAV, CENTRES)) == [(S, E, 1)]
    # Target 2 converging and 3 converged while 1 is under estimation: 1 keeps precedence.
    assert sup.step(2.0, {2: "converging", 3: "converging"}, UAV, CENTRES) == []
    assert sup.step(3.0, {3: "converged"}, UAV, CENTRES, {3: BCylinder((40.0, 40.0), 0.0, 2.0, 1.0)}) == []
    assert sup.current_target == 1
    # 1 is deregistered: resume search first, then map 3 (mapping beats estimation of 2).
    d = sup.step(4.0, {1: "deregistered"}, UAV, CENTRES)
    assert trans(d) == [(E, S, 1), (S, M, 3)]
    assert [x.t for x in d] == [4.0, 4.0]
    d = sup.mapping_done(9.0)
    assert trans(d) == [(M, S, 3), (S, E, 2)]


def test_fifo_among_converging_targets() -> None:
    sup = MotionSupervisor(MotionConfig(), end_detection="reported")
    sup.step(1.0, {3: "tracking"}, UAV, CENTRES)
    sup.step(1.5, {1: "converging"}, UAV, CENTRES)  # taken at once
    sup.step(2.0, {3: "converging"}, UAV, CENTRES)
    sup.step(2.5, {2: "converging"}, UAV, CENTRES)
    assert sup.converging_queue == [3, 2]
    d = sup.estimation_done(10.0)
    assert trans(d) == [(E, S, 1), (S, E, 3)] and d[0].drop_target
    assert sup.converging_queue == [2]


def test_duplicate_of_a_mapped_target_is_not_mapped_again() -> None:
    sup = MotionSupervisor(MotionConfig(), end_detection="reported")
    sup.step(1.0, {1: "converged"}, UAV, CENTRES, {1: CYL})
    sup.mapping_done(2.0)
    near = dict(CENTRES) | {4: [20.5, 0.3, 1.0]}
    assert sup.step(3.0, {4: "converged"}, UAV, near) == []
    assert sup.duplicates == {4: 1}


def test_target_under_estimation_converging_on_a_mapped_rock_is_not_mapped_again() -> None:
    # Closed loop, blender_field: a second target 0.73 m from a mapped one was estimated, converged
    # and mapped again, because the duplicate rule was checked only for targets waiting in the queue.
    sup = MotionSupervisor(MotionConfig(), end_detection="reported")
    sup.step(1.0, {1: "converged"}, UAV, CENTRES, {1: CYL})
    sup.mapping_done(2.0)
    near = dict(CENTRES) | {5: [20.6, 0.4, 1.1]}
    assert trans(sup.step(3.0, {5: "converging"}, UAV, near)) == [(S, E, 5)]
    d = sup.step(4.0, {5: "converged"}, UAV, near, {5: CYL})
    assert trans(d) == [(E, S, 5)] and "mapped target 1" in d[0].reason and not d[0].drop_target
    assert sup.duplicates == {5: 1} and 5 not in sup.mapped and sup.state is S
    # A converged target far from every mapped one is still mapped from estimation.
    far = dict(CENTRES) | {6: [25.0, 0.0, 1.0]}
    sup.step(5.0, {6: "converging"}, UAV, far)
    assert trans(sup.step(6.0, {6: "converged"}, UAV, far, {6: CYL})) == [(E, M, 6)]


def test_mapping_without_b_cylinder_still_decided() -> None:
    sup = MotionSupervisor(MotionConfig(), end_detection="reported")
    d = sup.step(1.0, {1: "converged"}, UAV, CENTRES)
    assert trans(d) == [(S, M, 1)] and d[0].plan is None and "no b-cylinder" in d[0].reason


def test_follow_report_fractions() -> None:
    planned = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    assert follow_report(planned, planned) == pytest.approx(1.0)
    # Flown 1.5 m beside the first half only: about half the plan within 2 m.
    flown = np.array([[0.0, 1.5, 0], [5.0, 1.5, 0]])
    assert follow_report(planned, flown) == pytest.approx(0.5 + 1.3 / 10, abs=0.03)
    assert follow_report(planned, flown + [0, 5, 0]) == 0.0
    # A trajectory is accepted as the plan too.
    sup_plan = MotionSupervisor(MotionConfig()).step(0.0, {1: "converging"}, UAV, CENTRES)[0].plan
    assert sup_plan is not None
    tr = sup_plan.trajectory
    assert follow_report(tr, tr.sample(np.linspace(0, tr.duration, 3000))[0]) == pytest.approx(1.0)
    assert math.isclose(follow_report(tr, np.zeros((1, 3))), 0.0, abs_tol=0.02)


def test_estimation_without_a_plan_ends_by_the_nominal_budget() -> None:
    cfg = MotionConfig()
    sup = MotionSupervisor(cfg)
    low_uav = np.array([0.0, 0.0, 0.5])  # below the target's centre: no estimation circle possible
    d = sup.step(0.0, {1: "converging"}, low_uav, CENTRES)
    assert trans(d) == [(S, E, 1)] and d[0].plan is None and "no estimation plan" in d[0].reason
    nominal = 2 * math.pi * cfg.search_altitude / math.tan(math.radians(cfg.gamma0_deg)) / cfg.v_max
    assert sup.step(cfg.replay_time_budget * nominal - 0.1, {}, low_uav, CENTRES) == []
    d = sup.step(cfg.replay_time_budget * nominal, {}, low_uav, CENTRES)
    assert trans(d) == [(E, S, 1)] and d[0].drop_target


def test_phase_report_counts_circles_flown() -> None:
    from pbrcli.motion.follow import phase_report
    from pbrcli.planning.plans import plan_mapping

    tall = BCylinder((20.0, 0.0), 0.0, 6.0, 1.0)
    plan = plan_mapping(tall, UAV, MotionConfig(), math.radians(60), t_start=100.0)
    t = 100.0 + np.arange(0.0, plan.duration, 0.2)
    pos = plan.trajectory.sample(t - 100.0)[0]
    full = phase_report(plan, t, pos, 100.0 + plan.duration)
    assert full.circles_planned == 3 and full.circles_flown == 3
    assert full.follow_fraction == pytest.approx(1.0)
    assert full.swept_deg == pytest.approx(3 * 360.0, abs=1.0)
    # The log stops half way: fewer circles, less of the path.
    half = phase_report(plan, t, pos, 100.0 + plan.duration / 2)
    assert half.circles_flown < 3 and half.follow_fraction < 0.7
    # Hovering beside the rock flies no circle at all.
    hover = phase_report(plan, t, np.tile(pos[:1], (len(t), 1)), 100.0 + plan.duration)
    assert hover.circles_flown == 0 and hover.swept_deg == 0.0


def test_a_converged_target_with_too_wide_a_b_cylinder_is_not_mapped() -> None:
    wide = BCylinder((20.0, 0.0), 0.0, 2.0, 4.9)
    sup = MotionSupervisor(MotionConfig(), end_detection="reported")
    sup.step(0.0, {1: "converging"}, UAV, CENTRES)
    d = sup.step(1.0, {1: "converged"}, UAV, CENTRES, {1: wide})
    assert trans(d) == [(E, S, 1)] and "max_mapping_radius" in d[0].reason and d[0].plan is None
    assert sup.too_wide == {1: 4.9} and 1 not in sup.mapped
    assert d[0].drop_target and 1 in sup.dropped  # dropped: the rock inside can be found again
    # from search, too: a converged target in the queue is passed over, the next one mapped
    sup = MotionSupervisor(MotionConfig(), end_detection="reported")
    d = sup.step(0.0, {1: "converged", 2: "converged"}, UAV, CENTRES, {1: wide, 2: CYL})
    assert trans(d) == [(S, M, 2)] and sup.too_wide == {1: 4.9}
