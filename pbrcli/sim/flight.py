"""Flights of the simulated UAV: a sequence of timed trajectory segments.

A :class:`Flight` is what the simulator samples: segments
(:class:`Segment`: a kind, a target, a start time and a
:class:`~pbrcli.planning.minsnap.Trajectory` of x, y, z, yaw) flown one after
the other; before the first and after the last the UAV rests. The paths
come from :mod:`pbrcli.planning` (the same lawn-mower, estimation circle,
mapping circles and minimum-snap trajectories that replay plans), so the
simulator flies what the method would.

:func:`scripted_flight` is the flight of ``pbrmap simulate`` without
``--closed-loop``: take-off, the lawn-mower search over the area at the
survey altitude, then for each PBR (in order of distance along the way) a
climb back to the survey altitude, the estimation circle around its true
centre, the mapping circles around its true b-cylinder (with the base
circle and the gimbal schedule of the plan: segments carry it, and
:meth:`Flight.depression` gives the camera's depression at any time; other
segments fly at the mount's ``camera.depression_deg``), and finally the
return home and landing. A closed-loop flight will append segments while it
runs (:meth:`Flight.append`) from the motion supervisor's plans.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pbrcli.config import Config
from pbrcli.geometry.camera import CameraModel
from pbrcli.planning.bcylinder import BCylinder
from pbrcli.planning.minsnap import Trajectory, min_snap_trajectory
from pbrcli.planning.plans import plan_estimation, plan_mapping, plan_survey

FloatArray = NDArray[np.float64]

# Segment kinds: what the UAV is doing (the camera records at the survey rate except
# during "estimation" and "mapping", as the authors' system records).
TAKEOFF, TRANSIT, SEARCH, ESTIMATION, MAPPING, LAND = (
    "takeoff", "transit", "search", "estimation", "mapping", "land")


@dataclass(frozen=True)
class Segment:
    """One flown trajectory: ``kind``, the PBR ``target`` (1-based, or None), flown from ``t_start`` (s)."""

    kind: str
    trajectory: Trajectory
    t_start: float
    target: int | None = None
    #: the gimbal's schedule (times from the segment's start s, depressions rad), linear between; None: the mount's
    gimbal: tuple[FloatArray, FloatArray] | None = None

    @property
    def t_end(self) -> float:
        return self.t_start + self.trajectory.duration


@dataclass
class Flight:
    """Segments flown back to back, times in seconds from the start of the flight."""

    segments: list[Segment] = field(default_factory=list)

    @property
    def duration(self) -> float:
        return self.segments[-1].t_end if self.segments else 0.0

    def append(self, kind: str, trajectory: Trajectory, target: int | None = None,
               gimbal: tuple[FloatArray, FloatArray] | None = None) -> Segment:
        """Fly ``trajectory`` after the current end (with the gimbal ``gimbal``, see :class:`Segment`); returns it."""
        seg = Segment(kind, trajectory, self.duration, target, gimbal)
        self.segments.append(seg)
        return seg

    def end_state(self) -> tuple[FloatArray, float]:
        """Position (3,) m and yaw (rad) at the end of the flight."""
        traj = self.segments[-1].trajectory
        p, _, _, yaw = traj.sample(np.array([traj.duration]))
        return p[0], float(yaw[0])

    def sample(self, t: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[np.int64]]:
        """Positions (T, 3) m, yaws (T,) rad and segment indices (T,) at flight times ``t`` (s)."""
        t = np.asarray(t, dtype=float).reshape(-1)
        starts = np.array([s.t_start for s in self.segments])
        idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.segments) - 1)
        pos = np.zeros((len(t), 3))
        yaw = np.zeros(len(t))
        for i in np.unique(idx):
            sel = idx == i
            seg = self.segments[int(i)]
            p, _, _, y = seg.trajectory.sample(t[sel] - seg.t_start)
            pos[sel], yaw[sel] = p, y
        return pos, yaw, idx


    def depression(self, t: FloatArray, default: float) -> FloatArray:
        """The gimbal's depression (T,) rad at flight times ``t`` (s): each segment's schedule, else ``default``."""
        t = np.asarray(t, dtype=float).reshape(-1)
        out = np.full(len(t), float(default))
        if not self.segments:
            return out
        starts = np.array([s.t_start for s in self.segments])
        idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self.segments) - 1)
        for i in np.unique(idx):
            seg = self.segments[int(i)]
            if seg.gimbal is not None:
                sel = idx == i
                out[sel] = np.interp(t[sel] - seg.t_start, seg.gimbal[0], seg.gimbal[1])
        return out


def goto(start: FloatArray, start_yaw: float, end: FloatArray, end_yaw: float, cfg: Config) -> Trajectory:
    """A straight minimum-snap hop from ``start`` to ``end`` (m), turning the yaw the short way (rad)."""
    end_yaw = start_yaw + (end_yaw - start_yaw + math.pi) % (2 * math.pi) - math.pi
    kp = np.array([[*start, start_yaw], [*end, end_yaw]], dtype=float)
    m = cfg.motion
    return min_snap_trajectory(kp, m.v_max, m.a_max, m.trajectory_degree, math.radians(m.yaw_rate_max_deg))


def _trajectory_start(traj: Trajectory) -> tuple[FloatArray, float]:
    p, _, _, yaw = traj.sample(np.array([0.0]))
    return p[0], float(yaw[0])


def ground_under_circle(cyl: BCylinder, radius: float, ground: Callable[[FloatArray], FloatArray],
                        n: int = 72) -> float:
    """The highest ground (m) on the circle of ``radius`` m around the b-cylinder's axis (``n`` samples)."""
    a = 2.0 * np.pi * np.arange(n) / n
    xy = np.column_stack([cyl.centre[0] + radius * np.cos(a), cyl.centre[1] + radius * np.sin(a)])
    return float(np.max(ground(xy)))


def scripted_flight(cfg: Config, camera: CameraModel, region: FloatArray, home: tuple[float, float],
                    altitude: float, targets: list[tuple[int, FloatArray, BCylinder]],
                    spacing: float | None = None, search: bool = True, estimation: bool = True,
                    mapping: bool = True, ground: Callable[[FloatArray], FloatArray] | None = None) -> Flight:
    """The scripted survey: take-off, search, estimation and mapping of each target, landing.

    ``region`` (K, 2) m is the survey polygon, ``home`` the take-off point
    (on the ground, z = 0), ``altitude`` m the search altitude (local z),
    ``targets`` the (id, centre (3,) m, b-cylinder) of each PBR to visit,
    ``spacing`` the lawn-mower line spacing (m; None derives it from the
    camera footprint and ``cfg.motion.side_overlap``), ``ground`` the terrain
    height (m) at (N, 2) points: the mapping plans keep the base circle
    clear of the highest ground under it (without it there is no base
    circle, see :func:`~pbrcli.planning.mapping.circles_with_base`).
    """
    m = cfg.motion
    flight = Flight()
    here = np.array([home[0], home[1], 0.0])
    yaw = 0.0
    flight.append(TAKEOFF, goto(here, yaw, np.array([home[0], home[1], altitude]), yaw, cfg))
    pos, yaw = flight.end_state()
    if search:
        survey = plan_survey(region, altitude, m, camera, math.radians(cfg.camera.depression_deg), spacing)
        p0, y0 = _trajectory_start(survey.trajectory)
        flight.append(TRANSIT, goto(pos, yaw, p0, y0, cfg))
        flight.append(SEARCH, survey.trajectory)
        pos, yaw = flight.end_state()
    remaining = list(targets)
    while remaining and (estimation or mapping):
        # Visit the nearest PBR next, as a searching UAV would meet them.
        k = int(np.argmin([np.hypot(*(c[:2] - pos[:2])) for _, c, _ in remaining]))
        tid, centre, cyl = remaining.pop(k)
        if pos[2] < altitude - 0.5:
            flight.append(TRANSIT, goto(pos, yaw, np.array([pos[0], pos[1], altitude]), yaw, cfg), tid)
            pos, yaw = flight.end_state()
        if estimation:
            plan = plan_estimation(centre, pos, m, target_id=tid, uav_yaw=yaw)
            flight.append(ESTIMATION, plan.trajectory, tid)
            pos, yaw = flight.end_state()
        if mapping:
            ground_z = None if ground is None else ground_under_circle(cyl, cyl.radius + m.r_m, ground)
            plan = plan_mapping(cyl, pos, m, math.radians(cfg.camera.hfov_deg), camera.vfov, target_id=tid,
                                uav_yaw=yaw, start_depression=math.radians(cfg.camera.depression_deg),
                                ground_z=ground_z)
            assert plan.gimbal is not None
            flight.append(MAPPING, plan.trajectory, tid, (plan.keypoint_times(), plan.gimbal))
            pos, yaw = flight.end_state()
    if pos[2] < altitude - 0.5:
        flight.append(TRANSIT, goto(pos, yaw, np.array([pos[0], pos[1], altitude]), yaw, cfg))
        pos, yaw = flight.end_state()
    above_home = np.array([home[0], home[1], altitude])
    if np.hypot(*(pos[:2] - above_home[:2])) > 0.5:
        flight.append(TRANSIT, goto(pos, yaw, above_home, yaw, cfg))
        pos, yaw = flight.end_state()
    flight.append(LAND, goto(pos, yaw, np.array([home[0], home[1], 0.0]), yaw, cfg))
    return flight
