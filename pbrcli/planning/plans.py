"""Plans: key points, their minimum-snap trajectory and (for mapping) the coverage check.

These are the three paths of the method, ready to fly or to compare with a
log: the search lawn-mower (:func:`plan_survey`), the b-cylinder estimation
circle (:func:`plan_estimation`) and the mapping circles
(:func:`plan_mapping`). Estimation and mapping plans start at the UAV's
position: a straight approach to the first key point, which lies on the UAV's
azimuth from the target's axis (so the approach never crosses the target),
where the UAV stops before it flies the circles.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbrcli.config import MotionConfig
from pbrcli.geometry.camera import CameraModel
from pbrcli.planning.bcylinder import BCylinder
from pbrcli.planning.coverage import Coverage, coverage
from pbrcli.planning.errors import PlanError
from pbrcli.planning.estimation import estimation_circle, yaw_towards
from pbrcli.planning.lawnmower import (
    check_polygon,
    footprint_depth,
    footprint_spacing,
    lawnmower,
    lawnmower_yaw,
)
from pbrcli.planning.mapping import base_circle_z, circle_waypoints, circles_with_base
from pbrcli.planning.minsnap import Trajectory, concatenate, min_snap_trajectory
from pbrcli.planning.survey_path import lawnmower_trajectory, with_run_in

FloatArray = NDArray[np.float64]

VIEW_INTERVAL = 1.0  # s between the planned views of the coverage check (<= 1 m at 1 m/s)


@dataclass(frozen=True)
class Plan:
    """A path to fly: ``kind`` ("survey", "estimation", "mapping" or "base"), its (N, 4) key points and trajectory.

    ``target_id`` and ``centre`` (3,) m name the target of an estimation or
    mapping plan, ``b_cylinder`` the cylinder mapped, ``coverage`` the
    mapping coverage, ``region`` (K, 2) m and ``spacing`` m the survey's.
    ``t_start`` is the log time (s) the plan starts at (0 when planned offline).
    """

    kind: str
    keypoints: FloatArray = field(compare=False)
    trajectory: Trajectory = field(compare=False)
    target_id: int | None = None
    centre: FloatArray | None = field(default=None, compare=False)
    b_cylinder: BCylinder | None = None
    coverage: Coverage | None = None
    region: FloatArray | None = field(default=None, compare=False)
    spacing: float | None = None
    t_start: float = 0.0
    n_circles: int = 0
    gimbal: FloatArray | None = field(default=None, compare=False)

    def keypoint_times(self) -> FloatArray:
        """Trajectory time (s) at which each key point is reached (N,).

        The trajectory passes its own key points at its breaks; a plan key
        point it skipped (a zero-length approach hop) gets the time of the
        next one, where the UAV already is.
        """
        tk, br = self.trajectory.keypoints, self.trajectory.breaks - self.trajectory.breaks[0]
        out = np.empty(len(self.keypoints))
        j = 0
        for i, k in enumerate(self.keypoints):
            out[i] = br[min(j, len(br) - 1)]
            if j < len(tk) and np.linalg.norm(tk[j, :3] - k[:3]) < 1e-6:
                j += 1
        return out

    def depression_at(self, t: ArrayLike) -> FloatArray | None:
        """Gimbal depression (rad) at trajectory times ``t`` (s): linear between key points; None without a gimbal plan.

        ``gimbal`` (N,) is the depression at each key point; between two key
        points the gimbal turns at a constant rate (before the first and after
        the last it holds).
        """
        if self.gimbal is None:
            return None
        return np.asarray(np.interp(np.asarray(t, dtype=float), self.keypoint_times(), self.gimbal))

    @property
    def duration(self) -> float:
        """Flight time of the trajectory (s)."""
        return self.trajectory.duration

    def roi(self) -> FloatArray | None:
        """The point the camera should look at (region of interest) (3,) m, or None for a survey."""
        if self.b_cylinder is not None:
            return self.b_cylinder.centre_3d
        return self.centre


def _traj(keypoints: FloatArray, cfg: MotionConfig) -> Trajectory:
    return min_snap_trajectory(keypoints, cfg.v_max, cfg.a_max, cfg.trajectory_degree,
                               math.radians(cfg.yaw_rate_max_deg))


def _start(uav_position: ArrayLike, axis_xy: ArrayLike, uav_yaw: float | None) -> FloatArray:
    p = np.asarray(uav_position, dtype=float).reshape(3)
    if not np.all(np.isfinite(p)):
        raise PlanError("the UAV position must be finite")
    yaw = yaw_towards(p, axis_xy) if uav_yaw is None else float(uav_yaw)
    return np.array([p[0], p[1], p[2], yaw])


def _join(start: FloatArray, path: FloatArray) -> FloatArray:
    """Prepend the start, shifting the path's yaw by whole turns so the first turn is the short one."""
    path = path.copy()
    path[:, 3] += 2 * math.pi * np.round((start[3] - path[0, 3]) / (2 * math.pi))
    return np.vstack([start[None, :], path])


def approach_then(keypoints: FloatArray, cfg: MotionConfig, n_approach: int = 1) -> Trajectory:
    """The trajectory of ``[start, via..., path...]``: straight hops, stopping at each, then the path.

    The first ``n_approach`` pieces are straight rest-to-rest hops (the
    approach); the rest is one minimum-snap trajectory. The approach meets the
    orbit at a right angle; stopping there (all pieces rest-to-rest, joined
    continuous to snap) is shorter and gentler than one snap-optimal curve
    forced through the corner. Zero-length hops are skipped.
    """
    parts = []
    for i in range(n_approach):
        a, b = keypoints[i], keypoints[i + 1]
        if np.linalg.norm(b[:3] - a[:3]) >= 1e-3 or abs(b[3] - a[3]) >= 1e-3:
            parts.append(_traj(keypoints[i:i + 2], cfg))
    parts.append(_traj(keypoints[n_approach:], cfg))
    return concatenate(parts)


def plan_estimation(centre: ArrayLike, uav_position: ArrayLike, cfg: MotionConfig, target_id: int | None = None,
                    uav_yaw: float | None = None, t_start: float = 0.0) -> Plan:
    """The estimation plan: from the UAV to the circle of radius ``(z_uav - C_e.z)/tan(gamma_0)``, then round it.

    ``cfg.estimation_turns`` turns with ``cfg.estimation_keypoints`` key
    points; yaw towards the axis (the UAV's current yaw ``uav_yaw``, rad, for
    the start when given, else towards the axis too).
    """
    c = np.asarray(centre, dtype=float).reshape(3)
    circle = estimation_circle(c, uav_position, math.radians(cfg.gamma0_deg), cfg.estimation_keypoints,
                               cfg.estimation_turns)
    kp = _join(_start(uav_position, c[:2], uav_yaw), circle)
    return Plan("estimation", kp, approach_then(kp, cfg), target_id=target_id, centre=c, t_start=t_start)


def plan_mapping(cyl: BCylinder, uav_position: ArrayLike, cfg: MotionConfig, hfov: float, vfov: float | None = None,
                 target_id: int | None = None, uav_yaw: float | None = None, t_start: float = 0.0,
                 start_depression: float | None = None, ground_z: float | None = None) -> Plan:
    """The mapping plan: from the UAV down to the first circle, the circles bottom to top, and the coverage.

    A UAV closer to the axis than the circles first flies out to their
    radius at its altitude, then down. Circles start on the UAV's azimuth
    from the axis; the last circle is
    closed (a key point back at its start) so every circle is flown whole.
    With ``cfg.base_circle`` and a known ground (``ground_z``, m: the highest
    ground under the circles) the lowest circle is the base circle
    (:func:`~pbrcli.planning.mapping.circles_with_base`, at least the
    clearance above the ground); without a ground the plan is the authors'. ``gimbal`` holds each key
    point's depression (rad): the circle's, and ``start_depression`` (rad;
    default the first circle's) at the UAV's position, so the gimbal turns
    during the approach. ``hfov`` / ``vfov`` (rad) are the camera's fields of
    view (the coverage check, with each view's own depression, and the band
    width check).
    """
    p = np.asarray(uav_position, dtype=float).reshape(3)
    d = p[:2] - cyl.axis_xy
    az0 = _azimuth(p, cyl)
    circles, depressions = circles_with_base(cyl, cfg, vfov, az0, ground_z)
    last = circles[-1]
    r_c = cyl.radius + cfg.r_m
    az_end = az0 + 2.0 * math.pi * len(circles)
    closing = np.array([[cyl.centre[0] + r_c * math.cos(az_end), cyl.centre[1] + r_c * math.sin(az_end),
                         last[0, 2], az_end + math.pi]])
    path = np.vstack([*circles, closing])
    gimbal = np.concatenate([np.full(len(c), dep) for c, dep in zip(circles, depressions, strict=True)]
                            + [[depressions[-1]]])
    start = _start(p, cyl.axis_xy, uav_yaw)
    first = depressions[0] if start_depression is None else float(start_depression)
    n_approach = 1
    if np.hypot(*d) < r_c - 1e-6:
        # Above the rock: first out to the circles' radius at the present altitude, then down,
        # so that the straight descent cannot cut through a tall b-cylinder.
        via = np.array([cyl.centre[0] + r_c * math.cos(az0), cyl.centre[1] + r_c * math.sin(az0), p[2], start[3]])
        path = np.vstack([via[None, :], path])
        gimbal = np.concatenate([[first], gimbal])
        n_approach = 2
    kp = _join(start, path)
    gimbal = np.concatenate([[first], gimbal])
    traj = approach_then(kp, cfg, n_approach)
    plan = Plan("mapping", kp, traj, target_id=target_id, centre=cyl.centre_3d, b_cylinder=cyl,
                t_start=t_start, n_circles=len(circles), gimbal=gimbal)
    t = np.append(np.arange(0.0, traj.duration, VIEW_INTERVAL), traj.duration)
    pos, _, _, yaw = traj.sample(t)
    dep = plan.depression_at(t)
    cov = coverage(cyl, np.column_stack([pos, yaw]), dep if dep is not None else math.radians(cfg.mapping_depression_deg),
                   math.radians(cfg.beta_deg), hfov, max_range=cfg.coverage_max_range)
    return dataclasses.replace(plan, coverage=cov)


def _azimuth(p: FloatArray, cyl: BCylinder) -> float:
    """The UAV's azimuth (rad) round the b-cylinder's axis (0 right above it)."""
    d = p[:2] - cyl.axis_xy
    return math.atan2(d[1], d[0]) if np.hypot(*d) > 1e-9 else 0.0


def plan_base_circle(cyl: BCylinder, uav_position: ArrayLike, cfg: MotionConfig, ground_z: float,
                     target_id: int | None = None, uav_yaw: float | None = None, t_start: float = 0.0,
                     start_depression: float | None = None) -> Plan:
    """The base circle flown after the authors' circles, once the ground under them has been measured.

    From the UAV (at the end of the mapping circles, on their radius
    ``r_e + r_m``) straight down to :func:`~pbrcli.planning.mapping.base_circle_z`
    (at least ``cfg.base_clearance`` above ``ground_z``, m, the highest
    ground under the circle), then one whole circle at that radius, starting
    on the UAV's azimuth, with the gimbal at ``base_depression_deg``
    (``start_depression``, rad, default the mapping depression, at the UAV).
    Kind ``"base"``. :class:`PlanError` when the circle would not be below the
    UAV (nothing lower to see).
    """
    p = np.asarray(uav_position, dtype=float).reshape(3)
    z_b = base_circle_z(cyl, cfg, ground_z)
    if not z_b < p[2] - 1e-6:
        raise PlanError(f"the base circle ({z_b:.2f} m) would not be below the UAV ({p[2]:.2f} m)")
    w = cfg.waypoints_per_circle
    # the last point closes the circle
    circle = circle_waypoints(cyl, cfg.r_m, z_b, _azimuth(p, cyl) + 2.0 * math.pi * np.arange(w + 1) / w)
    kp = _join(_start(p, cyl.axis_xy, uav_yaw), circle)
    first = math.radians(cfg.mapping_depression_deg) if start_depression is None else float(start_depression)
    gimbal = np.concatenate([[first], np.full(w + 1, math.radians(cfg.base_depression_deg))])
    return Plan("base", kp, approach_then(kp, cfg), target_id=target_id, centre=cyl.centre_3d, b_cylinder=cyl,
                t_start=t_start, n_circles=1, gimbal=gimbal)


def densify(path: FloatArray, max_segment: float) -> FloatArray:
    """Insert key points so that no straight piece of the (N, 4) path is longer than ``max_segment`` m.

    Long survey lines next to short crossings would give pieces whose
    durations differ by orders of magnitude (a badly conditioned snap
    system); evenly spaced key points along a line also keep the
    trajectory on it.
    """
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(1, int(math.ceil(np.linalg.norm(b[:3] - a[:3]) / max_segment - 1e-9)))
        f = (np.arange(1, n + 1) / n)[:, None]
        out.append(a[None, :] + f * (b - a)[None, :])
    return np.vstack(out)


def plan_survey(region: ArrayLike, altitude: float, cfg: MotionConfig, camera: CameraModel, depression: float,
                spacing: float | None = None, heading: float | None = None) -> Plan:
    """The search plan: a lawn-mower over the (K, 2) m region at ``altitude`` m, and its trajectory.

    ``spacing`` (m) defaults to :func:`footprint_spacing` for ``camera``
    looking ``depression`` rad below the horizon with ``cfg.side_overlap``.
    Each line is flown straight at its heading, with a turn in place and a
    straight crossing between lines
    (:func:`~pbrcli.planning.survey_path.lawnmower_trajectory`); with
    ``cfg.survey_run_in`` each line starts that many footprint depths
    (:func:`~pbrcli.planning.lawnmower.footprint_depth`) before the region.
    """
    poly = check_polygon(region)
    if spacing is None:
        spacing = footprint_spacing(camera, altitude, depression, cfg.side_overlap)
    path = lawnmower_yaw(lawnmower(poly, altitude, spacing, heading))
    if cfg.survey_run_in > 0:
        path = with_run_in(path, cfg.survey_run_in * footprint_depth(camera, altitude, depression))
    kp, traj = lawnmower_trajectory(path, cfg)
    return Plan("survey", kp, traj, region=poly, spacing=float(spacing))
