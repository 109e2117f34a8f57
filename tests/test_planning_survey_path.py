"""The lawn-mower as flown: straight lines at a fixed heading, turns in place, continuity and limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import ConvexHull

from pbrcli.config import MotionConfig
from pbrcli.geometry.camera import CameraModel
from pbrcli.planning.errors import PlanError
from pbrcli.planning.lawnmower import footprint_depth, lawnmower, lawnmower_yaw
from pbrcli.planning.minsnap import Trajectory
from pbrcli.planning.plans import plan_survey
from pbrcli.planning.survey_path import (
    lawnmower_trajectory,
    line_start_before,
    straight_line,
    with_run_in,
)


def _smooth_and_within(tr: Trajectory, cfg: MotionConfig) -> None:
    """Continuous from velocity to snap at every joint, at rest at both ends, within the limits (dense check)."""
    T = np.diff(tr.breaks)
    k = np.arange(tr.coeffs.shape[1])
    for r in range(1, 5):
        # Each piece's own polynomial at its end (s = 1) against the next one's at its start (s = 0):
        # the one-sided limits at the joint, exactly.
        fac = np.array([math.perm(int(j), r) for j in k], dtype=float)
        left = np.einsum("k,nkd->nd", fac, tr.coeffs[:-1]) / (T[:-1] ** r)[:, None]
        right = fac[r] * tr.coeffs[1:, r, :] / (T[1:] ** r)[:, None]
        assert np.abs(left - right).max(initial=0.0) <= 1e-6 * max(1.0, float(np.abs(left).max(initial=0.0)))
        assert np.abs(tr.derivative([0.0, tr.duration], r)).max() < 1e-6
    t = np.linspace(0.0, tr.duration, 40000)
    _, v, a, _ = tr.sample(t)
    w = tr.derivative(t, 1)[:, 3]
    assert np.linalg.norm(v, axis=1).max() <= cfg.v_max * (1 + 1e-6)
    assert np.linalg.norm(a, axis=1).max() <= cfg.a_max * (1 + 1e-6)
    assert np.abs(w).max() <= math.radians(cfg.yaw_rate_max_deg) * (1 + 1e-6)


def test_a_long_line_ramps_cruises_and_brakes_on_the_segment_at_constant_yaw() -> None:
    cfg = MotionConfig()
    a, b = np.array([-28.0, -16.8, 15.0]), np.array([28.0, -16.8, 15.0])
    tr = straight_line(a, b, 0.3, cfg)
    # Ramp: T_r = (35/16) v / a_max = 2.19 s and 1.09 m each; cruise 53.8 m at 0.999 m/s.
    t_r = 35.0 / 16.0 * 0.999 / 0.999
    assert tr.duration == pytest.approx(2 * t_r + (56.0 - 0.999 * t_r) / 0.999, rel=1e-9)
    t = np.linspace(0.0, tr.duration, 20000)
    p, v, _, yaw = tr.sample(t)
    assert np.abs(p[:, 1] + 16.8).max() < 1e-9 and np.abs(p[:, 2] - 15.0).max() < 1e-9  # on the line
    assert np.all(np.diff(p[:, 0]) >= -1e-12)  # never backwards
    assert np.allclose(yaw, 0.3)
    assert np.allclose(p[[0, -1]], [a, b])
    cruise = (t > t_r + 1e-6) & (t < tr.duration - t_r - 1e-6)
    assert np.allclose(np.linalg.norm(v[cruise], axis=1), 0.999)
    _smooth_and_within(tr, cfg)


def test_a_line_shorter_than_its_two_ramps_is_one_rest_to_rest_piece_still_straight() -> None:
    cfg = MotionConfig()
    tr = straight_line([0.0, 0.0, 5.0], [1.2, 0.9, 5.0], 1.0, cfg)
    p, _, _, yaw = tr.sample(np.linspace(0, tr.duration, 500))
    # On the segment: the cross-track component along the normal (-0.6, 0.8) stays zero.
    assert np.abs(p[:, :2] @ np.array([-0.6, 0.8])).max() < 1e-9
    assert np.allclose(yaw, 1.0)
    _smooth_and_within(tr, cfg)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), v_max=st.floats(0.3, 4.0), a_max=st.floats(0.3, 4.0))
def test_random_lawnmowers_fly_straight_lines_and_stay_within_limits(seed: int, v_max: float, a_max: float) -> None:
    rng = np.random.default_rng(seed)
    cfg = MotionConfig(v_max=v_max, a_max=a_max)
    pts = rng.uniform(-60, 60, (8, 2))
    region = pts[ConvexHull(pts).vertices]  # a convex polygon: simple
    path = lawnmower_yaw(lawnmower(region, 12.0, float(rng.uniform(4, 15)), float(rng.uniform(-3, 3))))
    kp, tr = lawnmower_trajectory(path, cfg)
    _smooth_and_within(tr, cfg)
    # Every line is flown straight at its own heading: along each line the position stays on the
    # segment between its ends and the yaw is the line's.
    for i in range(0, len(path) - 1, 2):
        s, e = path[i], path[i + 1]
        j = int(np.argmin(np.linalg.norm(tr.keypoints[:, :3] - s[:3], axis=1) + np.abs(tr.keypoints[:, 3] - s[3])))
        t0 = tr.breaks[j]
        length = float(np.linalg.norm(e[:3] - s[:3]))
        if length < 1e-6:
            continue
        t1 = t0 + tr.duration  # until the end point is reached
        ends = np.flatnonzero(np.linalg.norm(tr.keypoints[:, :3] - e[:3], axis=1) < 1e-6)
        t1 = float(tr.breaks[ends[ends > j][0]])
        p, _, _, yaw = tr.sample(np.linspace(t0, t1, 400))
        u = (e[:3] - s[:3]) / length
        off = (p - s[:3]) - ((p - s[:3]) @ u)[:, None] * u[None, :]
        assert np.abs(off).max() < 1e-6
        assert np.allclose(yaw, s[3], atol=1e-9)
    # The mission key points are the line ends, with the turn points in between.
    assert np.allclose(kp[0], path[0]) and np.allclose(kp[-1], path[-1])


def test_the_uav_turns_in_place_at_a_line_end_then_crosses_with_the_next_heading() -> None:
    cfg = MotionConfig()
    region = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 20.0], [0.0, 20.0]])
    path = lawnmower_yaw(lawnmower(region, 10.0, 10.0))
    kp, tr = lawnmower_trajectory(path, cfg)
    # First line east along y = 5, turn at (40, 5) from 0 to pi (towards the crossing, counter-clockwise),
    # cross north to (40, 15) looking west, then the second line west.
    assert np.allclose(kp[:5, :2], [[0, 5], [40, 5], [40, 5], [40, 15], [0, 15]])
    assert np.allclose(kp[:5, 3], [0.0, 0.0, math.pi, math.pi, math.pi])
    j = 4  # ramp, cruise, braking: the turn is the fourth piece
    p, _, _, yaw = tr.sample(np.linspace(tr.breaks[j - 1], tr.breaks[j], 50))
    assert np.allclose(p[:, :2], [40.0, 5.0]) and yaw[0] == pytest.approx(0.0) and yaw[-1] == pytest.approx(math.pi)
    assert np.all(np.diff(yaw) >= -1e-12)


def test_plan_survey_is_straight_lines_where_the_single_curve_swung_off_them() -> None:
    cfg = MotionConfig()
    cam = CameraModel.from_fov(640, 480, 60.0)
    region = np.array([[-28.0, -20.0], [28.0, -20.0], [28.0, 20.0], [-28.0, 20.0]])
    sv = plan_survey(region, 15.0, cfg, cam, math.radians(60.0))
    t = np.arange(0.0, sv.duration, 0.05)
    p, v, _, yaw = sv.trajectory.sample(t)
    moving_east_west = np.abs(v[:, 0]) > 0.05
    # On every line (moving along x) the UAV is on one of the four lines and heads along it.
    lines = np.array([-16.8, -5.6, 5.6, 16.8])
    assert np.abs(p[moving_east_west, 1][:, None] - lines[None, :]).min(axis=1).max() < 1e-6
    heading = np.where(v[moving_east_west, 0] > 0, 0.0, math.pi)
    assert np.abs(np.angle(np.exp(1j * (yaw[moving_east_west] - heading)))).max() < 1e-9
    # Inside the region's bounds everywhere (the curve through the corners left it by 3.7 m).
    assert p[:, 1].min() >= -20.0 and p[:, 1].max() <= 20.0 and np.abs(p[:, 0]).max() <= 28.0 + 1e-9
    # Four 56 m lines at 1 m/s, three 11.2 m crossings and three half turns at 45 deg/s: about 5 minutes.
    assert 280.0 < sv.duration < 320.0


def test_line_start_before_finds_the_lines_first_piece_not_the_crossing_or_the_turn() -> None:
    cfg = MotionConfig()
    region = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 20.0], [0.0, 20.0]])
    _, tr = lawnmower_trajectory(lawnmower_yaw(lawnmower(region, 10.0, 10.0)), cfg)
    br = tr.breaks
    # pieces: line 1 (0, 1, 2), turn (3), crossing (4, 5, 6), line 2 (7, 8, 9)
    assert line_start_before(tr, 0.5 * (br[1] + br[2])) == br[0]
    assert line_start_before(tr, 0.5 * (br[3] + br[4])) == br[3]
    assert line_start_before(tr, 0.5 * (br[5] + br[6])) == br[4]
    assert line_start_before(tr, 0.5 * (br[8] + br[9])) == br[7]


def test_footprint_depth_of_the_default_camera() -> None:
    cam = CameraModel.from_fov(640, 480, 60.0)
    # vfov/2 = atan(0.43301) = 23.41 deg: rows at 83.41 and 36.59 deg below the horizon from 15 m.
    far, near = 15.0 / math.tan(math.radians(60.0 - 23.4132)), 15.0 / math.tan(math.radians(60.0 + 23.4132))
    assert footprint_depth(cam, 15.0, math.radians(60.0)) == pytest.approx(far - near, abs=1e-3)
    assert footprint_depth(cam, 15.0, math.radians(60.0)) == pytest.approx(18.475, abs=1e-3)
    with pytest.raises(PlanError):
        footprint_depth(cam, 15.0, math.radians(20.0))  # the top row above the horizon



def test_run_in_moves_each_line_start_back_along_its_line_only() -> None:
    region = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 20.0], [0.0, 20.0]])
    path = lawnmower_yaw(lawnmower(region, 10.0, 10.0))
    ran = with_run_in(path, 7.5)
    # Line 1 east from (0, 5): starts at (-7.5, 5); line 2 west from (40, 15): starts at (47.5, 15); ends unchanged.
    assert np.allclose(ran[:, :2], [[-7.5, 5.0], [40.0, 5.0], [47.5, 15.0], [0.0, 15.0]])
    assert np.allclose(ran[:, 2:], path[:, 2:])
    assert np.array_equal(with_run_in(path, 0.0), path)
    cam = CameraModel.from_fov(640, 480, 60.0)
    on = plan_survey(region, 15.0, MotionConfig(survey_run_in=1.0), cam, math.radians(60.0))
    assert on.keypoints[0, 0] == pytest.approx(-footprint_depth(cam, 15.0, math.radians(60.0)))
