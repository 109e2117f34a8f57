"""The lawn-mower as it is flown: straight lines at a fixed heading, turns in place at their ends.

A survey line is where the detector has to follow rocks for long enough to
register them as targets and to update them at six keyframes. One
minimum-snap curve through every line end would cut the corners: on a
56 m x 40 m area with 11.2 m spacing it swung up to 7 m off its lines and
its heading by up to 140 degrees along them, so that rocks crossed the image
sideways in a few seconds (docs/simulator.md, "Closed loop"). Here each line
is flown straight at a constant heading, accelerating from rest to the
cruise speed, cruising, and braking to rest at its end; the UAV then turns
in place towards the next line and crosses to it with its new heading (the
camera then looks back over the region during the crossing, not out of it).

Ramps. Speed along a line follows ``v(t) = v_c S(t / T_r)`` during the
ramp-up, with ``S(x) = 35 x^4 - 84 x^5 + 70 x^6 - 20 x^7`` (the smoothstep
whose first three derivatives vanish at both ends): acceleration, jerk and
snap are zero where the ramp meets rest and where it meets the cruise, so
the whole line is continuous up to snap like every minimum-snap trajectory.
Distance along the ramp is ``v_c T_r R(x)``, ``R(x) = 7 x^5 - 14 x^6 +
10 x^7 - 5 x^8 / 2`` (``R(1) = 1/2``); the peak acceleration is
``v_c S'(1/2) / T_r = (35/16) v_c / T_r``, so ``T_r = (35/16) v_c / a_max``
(2.19 s and 1.09 m at 1 m/s and 1 m/s^2). A line too short to reach the
cruise speed is one rest-to-rest minimum-snap piece.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.polynomial import Polynomial
from numpy.typing import ArrayLike, NDArray

from pbrcli.config import MotionConfig
from pbrcli.planning.errors import PlanError
from pbrcli.planning.minsnap import LIMIT_MARGIN, Trajectory, concatenate, min_snap_trajectory

FloatArray = NDArray[np.float64]

_RAMP = Polynomial([0, 0, 0, 0, 0, 7.0, -14.0, 10.0, -2.5])  # R(x): distance over v_c T_r
_RAMP_UP: FloatArray = np.asarray(_RAMP.coef, dtype=float)
# Braking: distance v_c T_r (1/2 - R(1 - x)), speed v_c S(1 - x).
_RAMP_DOWN: FloatArray = np.asarray((0.5 - _RAMP(Polynomial([1.0, -1.0]))).coef, dtype=float)
_PEAK = 35.0 / 16.0  # max S'(x), at x = 1/2


def _limits(cfg: MotionConfig) -> tuple[float, float, float]:
    return cfg.v_max, cfg.a_max, math.radians(cfg.yaw_rate_max_deg)


def _rest_to_rest(a: FloatArray, b: FloatArray, cfg: MotionConfig) -> Trajectory:
    v, acc, w = _limits(cfg)
    return min_snap_trajectory(np.vstack([a, b]), v, acc, cfg.trajectory_degree, w)


def straight_line(start: ArrayLike, end: ArrayLike, yaw: float, cfg: MotionConfig) -> Trajectory:
    """Rest-to-rest flight along the segment ``start`` -> ``end`` (3,) m at constant ``yaw`` (rad).

    Ramp up, cruise at ``LIMIT_MARGIN * v_max`` (m/s), ramp down (module
    docstring); the position never leaves the segment. Segments shorter than
    the two ramps are one minimum-snap piece (also straight: its axes are one
    polynomial scaled by the segment's direction).
    """
    a = np.asarray(start, dtype=float).reshape(3)
    b = np.asarray(end, dtype=float).reshape(3)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and math.isfinite(yaw)):
        raise PlanError("a survey line needs finite end points and heading")
    v_max, a_max, w_max = _limits(cfg)
    v_c = LIMIT_MARGIN * v_max
    t_r = _PEAK * v_c / (LIMIT_MARGIN * a_max)
    d_r = 0.5 * v_c * t_r
    length = float(np.linalg.norm(b - a))
    if length <= 2.0 * d_r + 1e-6:
        return _rest_to_rest(np.array([*a, yaw]), np.array([*b, yaw]), cfg)
    u = (b - a) / length
    n = cfg.trajectory_degree + 1
    profiles = [
        (t_r, 0.0, v_c * t_r * _RAMP_UP),
        ((length - 2.0 * d_r) / v_c, d_r, np.array([0.0, length - 2.0 * d_r])),
        (t_r, length - d_r, v_c * t_r * _RAMP_DOWN),
    ]
    coeffs = np.zeros((3, n, 4))
    durations = np.empty(3)
    for i, (T, offset, c) in enumerate(profiles):
        c = np.pad(c, (0, n - len(c)))
        c[0] += offset
        coeffs[i, :, :3] = c[:, None] * u[None, :]
        coeffs[i, 0, :3] += a
        coeffs[i, 0, 3] = yaw
        durations[i] = T
    breaks = np.concatenate([[0.0], np.cumsum(durations)])
    along = np.array([0.0, d_r, length - d_r, length])
    kp = np.column_stack([a[None, :] + along[:, None] * u[None, :], np.full(4, yaw)])
    traj = Trajectory(breaks, coeffs, kp, v_max, a_max, w_max)
    v, acc, w = traj.peaks()
    return Trajectory(breaks, coeffs, kp, v_max, a_max, w_max, v, acc, w)


def with_run_in(path: ArrayLike, run_in: float) -> FloatArray:
    """The lawn-mower path (N, 4) with each line's start moved ``run_in`` m back along the line.

    A forward-looking camera sees the ground from the footprint's near edge
    to its far one ahead of the UAV; a rock less than the footprint's depth
    from a line's start is already inside the footprint when the line starts,
    and gets a shorter pass than the rest. Starting each line one footprint
    depth earlier gives every point of the region a whole pass.
    """
    p = np.array(path, dtype=float)
    if run_in <= 0:
        return p
    for i in range(0, len(p) - 1, 2):
        d = p[i + 1, :3] - p[i, :3]
        n = float(np.linalg.norm(d))
        if n > 1e-9:
            p[i, :3] -= run_in * d / n
    return p


def lawnmower_trajectory(path: ArrayLike, cfg: MotionConfig) -> tuple[FloatArray, Trajectory]:
    """Key points (M, 4) and trajectory of a lawn-mower path (N, 4) x, y, z (m), yaw (rad) of line ends.

    ``path`` is :func:`~pbrcli.planning.lawnmower.lawnmower_yaw`'s output:
    pairs of line ends, each line's yaw along it, the yaw unwrapped across
    the crossings. Each line is a :func:`straight_line`; between lines the
    UAV turns in place to the next line's yaw, then crosses straight to the
    next line's start at that yaw. The key points are the line ends with a
    repeated end point for each turn (what a mission file lists).
    """
    p = np.asarray(path, dtype=float)
    if p.ndim != 2 or p.shape[1] != 4 or len(p) < 2:
        raise PlanError(f"a lawn-mower path must be (N >= 2, 4) x, y, z, yaw, got shape {p.shape}")
    parts: list[Trajectory] = []
    keys: list[FloatArray] = [p[0]]
    for i in range(0, len(p) - 1, 2):
        s, e = p[i], p[i + 1]
        if np.linalg.norm(e[:3] - s[:3]) > 1e-6:
            parts.append(straight_line(s[:3], e[:3], float(s[3]), cfg))
        keys.append(e)
        if i + 2 < len(p):
            nxt = p[i + 2]
            turned = np.array([*e[:3], nxt[3]])
            if abs(nxt[3] - e[3]) > 1e-9:
                parts.append(_rest_to_rest(e, turned, cfg))
                keys.append(turned)
            if np.linalg.norm(nxt[:3] - e[:3]) > 1e-6:
                parts.append(straight_line(e[:3], nxt[:3], float(nxt[3]), cfg))
                keys.append(nxt)
    if not parts:
        raise PlanError("a lawn-mower path needs two distinct points")
    return np.vstack(keys), concatenate(parts)


def line_start_before(traj: Trajectory, tau: float) -> float:
    """Time (s) at which the straight flight that ``traj`` is on at ``tau`` (s) began.

    Walks back from the piece containing ``tau`` over the pieces before it
    that fly the same way: the same constant yaw and the same direction of
    travel (a line's ramp, cruise and braking pieces), so that a line's
    start is found but neither the crossing before it nor the turn. Used to
    resume a search no earlier than the start of the line it was left on.
    """
    br = traj.breaks
    kp = traj.keypoints
    i = int(np.clip(np.searchsorted(br, tau, side="right") - 1, 0, len(br) - 2))
    step = np.diff(kp[:, :3], axis=0)
    norm = np.linalg.norm(step, axis=1)
    direction = np.where(norm[:, None] > 1e-9, step / np.maximum(norm, 1e-12)[:, None], 0.0)
    yaw_change = np.abs(np.diff(kp[:, 3]))

    def same_way(k: int) -> bool:
        return bool(yaw_change[k] < 1e-9 and yaw_change[k + 1] < 1e-9 and norm[k] > 1e-9
                    and float(direction[k] @ direction[k + 1]) > 1.0 - 1e-6)

    while i > 0 and same_way(i - 1):
        i -= 1
    return float(br[i])
