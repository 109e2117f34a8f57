"""Minimum-snap trajectories: through the key points, continuous to snap, within the limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbrcli.planning.errors import PlanError
from pbrcli.planning.minsnap import min_snap_trajectory


def _check(kp: np.ndarray, v_max: float, a_max: float, degree: int = 9) -> None:
    tr = min_snap_trajectory(kp, v_max, a_max, degree)
    # Through every key point (yaw unwrapped) at the piece boundaries.
    p = tr.derivative(tr.breaks, 0)
    assert np.allclose(p, tr.keypoints, atol=1e-6)
    scale = [1.0, v_max, a_max, a_max, a_max]
    for r in range(1, 5):
        # Continuity of velocity ... snap: left and right limits at each joint agree.
        eps = 1e-9 * tr.duration
        left = tr.derivative(tr.breaks[1:-1] - eps, r)
        right = tr.derivative(tr.breaks[1:-1] + eps, r)
        tol = 1e-5 * scale[r] * max(1.0, float(np.abs(left).max(initial=0.0)))
        assert np.abs(left - right).max(initial=0.0) <= tol
        # At rest at both ends.
        assert np.abs(tr.derivative([0.0, tr.duration], r)).max() < 1e-6
    # Limits on an independent, denser sampling than the planner's own check.
    t = np.linspace(0.0, tr.duration, 20000)
    _, v, a, _ = tr.sample(t)
    assert np.linalg.norm(v, axis=1).max() <= v_max * (1 + 1e-6)
    assert np.linalg.norm(a, axis=1).max() <= a_max * (1 + 1e-6)
    # Not absurdly slow: some limit is close to binding.
    assert max(tr.max_speed / v_max, tr.max_acceleration / a_max, tr.max_yaw_rate / tr.yaw_rate_max) > 0.95


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 12), v_max=st.floats(0.3, 5.0), a_max=st.floats(0.3, 5.0))
def test_random_keypoints_continuity_and_limits(seed: int, n: int, v_max: float, a_max: float) -> None:
    rng = np.random.default_rng(seed)
    kp = np.column_stack([rng.uniform(-20, 20, (n, 3)), rng.uniform(-4, 4, n)])
    _check(kp, v_max, a_max)


@pytest.mark.parametrize("degree", [9, 10, 11])
def test_degrees_nine_and_up(degree: int) -> None:
    rng = np.random.default_rng(degree)
    kp = np.column_stack([rng.uniform(-5, 5, (6, 3)), np.zeros(6)])
    _check(kp, 1.0, 1.0, degree)


def test_uniform_scaling_meets_acceleration_limit_when_it_binds() -> None:
    # A zig-zag with a tiny acceleration limit: acceleration, not speed, must bind.
    kp = np.array([[0, 0, 0, 0], [5, 5, 0, 0], [10, 0, 0, 0], [15, 5, 0, 0]], dtype=float)
    tr = min_snap_trajectory(kp, 10.0, 0.05)
    assert tr.max_acceleration == pytest.approx(0.05, rel=0.01)
    assert tr.max_speed < 10.0


def test_yaw_is_unwrapped_through_pi() -> None:
    kp = np.array([[0, 0, 0, 3.0], [10, 0, 0, -3.0]])  # -3 is 3 + 0.283 the short way
    tr = min_snap_trajectory(kp, 1.0, 1.0)
    yaw = tr.sample(np.linspace(0, tr.duration, 100))[3]
    assert yaw[-1] == pytest.approx(2 * math.pi - 3.0)
    assert np.all(np.diff(yaw) >= -1e-12)


@pytest.mark.parametrize("v,a", [(0.0, 1.0), (1.0, 0.0), (-1.0, 1.0), (1.0, float("nan"))])
def test_bad_limits_refused(v: float, a: float) -> None:
    with pytest.raises(PlanError, match="limit"):
        min_snap_trajectory(np.array([[0, 0, 0, 0], [1, 0, 0, 0]], dtype=float), v, a)


def test_degenerate_keypoints_refused() -> None:
    with pytest.raises(PlanError):
        min_snap_trajectory(np.zeros((3, 4)), 1.0, 1.0)
    with pytest.raises(PlanError):
        min_snap_trajectory(np.array([[0, 0, 0, 0], [1, 0, 0, 0]]), 1.0, 1.0, degree=7)


def test_concatenated_approach_stops_at_the_circle_and_stays_smooth() -> None:
    from pbrcli.config import MotionConfig
    from pbrcli.planning.plans import plan_estimation

    plan = plan_estimation([0.0, 0.0, 1.0], [10.0, 0.0, 15.0], MotionConfig())
    tr = plan.trajectory
    # The approach ends at the circle's first key point (14 m east of the axis) at rest.
    j = int(np.argmin(np.abs(np.linalg.norm(tr.derivative(tr.breaks)[:, :3] - [14.0, 0.0, 15.0], axis=1))))
    assert 0 < j < len(tr.breaks) - 1
    for r in range(1, 5):
        assert np.abs(tr.derivative([tr.breaks[j]], r)).max() < 1e-9
        eps = 1e-9 * tr.duration
        left = tr.derivative(tr.breaks[1:-1] - eps, r)
        right = tr.derivative(tr.breaks[1:-1] + eps, r)
        assert np.abs(left - right).max() < 1e-5
    t = np.linspace(0, tr.duration, 20000)
    _, v, a, _ = tr.sample(t)
    assert np.linalg.norm(v, axis=1).max() <= 1.0 + 1e-6 and np.linalg.norm(a, axis=1).max() <= 1.0 + 1e-6
    assert np.allclose(tr.derivative(tr.breaks)[:, :3], tr.keypoints[:, :3], atol=1e-6)
