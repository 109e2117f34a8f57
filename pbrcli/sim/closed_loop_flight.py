"""The closed-loop UAV's flight controller: the setpoint it follows, switched by motion decisions.

:class:`DecisionFlight` is the simulated autopilot of ``pbrmap simulate
--closed-loop``. It starts with the take-off and the lawn-mower search; each
:class:`~pbrcli.motion.supervisor.MotionDecision` of the replay pipeline's
motion supervisor switches what it flies:

- to estimation or mapping: the decision's plan (its minimum-snap
  trajectory, started at the decision's log time ``plan.t_start``); at the
  plan's end the UAV hovers there until the supervisor decides again (it
  decides from the logged positions, as in replay);
- to search: a straight hop back to the lawn-mower ``rewind`` metres before
  where it was left (re-visiting: see below), then the rest of the
  lawn-mower from there; once it is done, the return home and the landing.

Re-visiting. Targets are generated only while searching, and a target
needs six keyframe updates (about 9 m of flight along a line at a 1.5 m
keyframe distance) before it can become converging. A rock that was in the
camera's footprint when the UAV left the line for another target lost its
track during the other target's estimation and mapping (it was
deregistered as missing), and resuming exactly where the line was left
shows it again only over what remains of the footprint ahead of it. So the
search resumes ``rewind`` metres back along the line it left (the
footprint's depth along the track, by default), but never before that
line's start, nor before the point where the previous resume began, so that
the search always progresses.

A mapping decision without a plan (no b-cylinder could be fitted) is flown
as one estimation circle round the target's centre, the full sweep the
supervisor then waits for; an estimation decision without a plan hovers
(the supervisor's time budget ends it). Times are log times (s); the setpoint
is in the local frame of the logged poses (m, rad), which is what a flight
controller tracks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.config import Config
from pbrcli.planning.errors import PlanError
from pbrcli.planning.minsnap import Trajectory
from pbrcli.planning.plans import plan_estimation
from pbrcli.planning.survey_path import line_start_before
from pbrcli.sim.flight import ESTIMATION, LAND, MAPPING, SEARCH, TAKEOFF, TRANSIT, goto

FloatArray = NDArray[np.float64]

HOVER = "hover"  # holding a point (end of a plan the supervisor has not yet ended, or landed)


@dataclass
class FlownSegment:
    """One piece of the flight: ``kind``, ``target``, flown from ``t_start`` to ``t_end`` (s, log time).

    ``trajectory`` is sampled at ``offset + t - t_start`` (s); None holds ``hold``
    (x, y, z m, yaw rad). ``t_end`` is the planned end until the segment is cut short.
    """

    kind: str
    t_start: float
    t_end: float
    target: int | None = None
    trajectory: Trajectory | None = None
    offset: float = 0.0
    hold: FloatArray | None = None
    plan: Any = None  # the Plan flown, whose gimbal schedule the camera follows (mapping)

    def sample(self, t: float) -> FloatArray:
        """The setpoint (x, y, z m, yaw rad) at log time ``t`` (clamped to the segment)."""
        if self.trajectory is None:
            assert self.hold is not None
            return self.hold.copy()
        tau = min(max(self.offset + t - self.t_start, 0.0), self.trajectory.duration)
        p, _, _, yaw = self.trajectory.sample(np.array([tau]))
        return np.array([p[0, 0], p[0, 1], p[0, 2], yaw[0]])

    def to_record(self, t_last: float) -> dict[str, Any]:
        """The truth file's record: ``kind``, ``target``, ``t_start``, ``t_end`` (s, 6 decimals, at most ``t_last``)."""
        return {"kind": self.kind, "target": self.target, "t_start": round(self.t_start, 6),
                "t_end": round(min(self.t_end, t_last), 6)}


def _hold_segment(kind: str, t: float, point: FloatArray, target: int | None = None) -> FlownSegment:
    return FlownSegment(kind, t, math.inf, target, None, 0.0, np.asarray(point, dtype=float).copy())


class DecisionFlight:
    """The setpoint of the closed-loop UAV (module docstring).

    Parameters
    ----------
    cfg : Config
        Limits (``cfg.motion``) for the hops between plans.
    survey : Trajectory
        The lawn-mower search trajectory (time from 0, s).
    home : (2,) m
        Take-off point (on the ground, z = 0).
    altitude : float
        Search altitude (m, local z).
    t0 : float
        Log time of the take-off (s).
    rewind : float
        How far back along its line (m) the search resumes after an
        interruption (module docstring); 0 resumes where it was left.
    """

    def __init__(self, cfg: Config, survey: Trajectory, home: tuple[float, float], altitude: float,
                 t0: float, rewind: float = 0.0) -> None:
        if not (rewind >= 0 and math.isfinite(rewind)):
            raise ValueError(f"rewind must be a finite distance >= 0 m, got {rewind}")
        self.cfg = cfg
        self.survey = survey
        self.home = np.array([home[0], home[1], 0.0])
        self.altitude = float(altitude)
        self.rewind = float(rewind)
        self.search_tau = 0.0  # s along the lawn-mower already flown
        self._left_search = False  # search_tau was set on leaving the lawn-mower (not yet rewound)
        self._resumed_tau = 0.0  # where the last resumed search began (s along the lawn-mower)
        self.search_done = False
        self.landed = False
        self.segments: list[FlownSegment] = []
        start = np.array([*self.home, 0.0])
        self._start(self._hop(TAKEOFF, t0, start, np.array([home[0], home[1], altitude, 0.0])))
        self._last = start

    # ---- what is flown now --------------------------------------------------------------------
    @property
    def current(self) -> FlownSegment:
        """The segment being flown."""
        return self.segments[-1]

    @property
    def kind(self) -> str:
        """The current segment's kind (the camera records at the camera rate in estimation and mapping)."""
        return self.current.kind

    def setpoint(self, t: float) -> FloatArray:
        """The setpoint (x, y, z m, yaw rad) at log time ``t``; chains the search segments as they end."""
        while t >= self.current.t_end and self.current.kind not in (ESTIMATION, MAPPING):
            self._next_search_segment(self.current.t_end, self.current.sample(self.current.t_end))
        self._last = self.current.sample(t)
        return self._last

    def decide(self, decision: Any, t: float, centre: FloatArray | None = None) -> None:
        """Fly what ``decision`` (a MotionDecision) says, from log time ``t`` (s).

        ``centre`` (3,) m is the target's current centre, used only when a
        mapping decision carries no plan.
        """
        to = str(getattr(decision.to_state, "value", decision.to_state))
        cur = self.current
        if cur.kind == SEARCH:  # leaving the lawn-mower: remember where
            self.search_tau = min(cur.offset + t - cur.t_start, self.survey.duration)
            self._left_search = True
        here = self._last
        tid = decision.target_id
        if to == "search":
            self._cut(t)
            self._resume_search(t, here)
            return
        plan = decision.plan
        if plan is None and to == "mapping" and centre is not None:
            try:
                plan = plan_estimation(centre, here[:3], self.cfg.motion, target_id=tid, t_start=t)
            except PlanError:
                plan = None
        self._cut(t)
        kind = ESTIMATION if to == "estimation" else MAPPING
        if plan is None:
            self._start(_hold_segment(kind, t, here, tid))
        else:
            t_start = float(plan.t_start)
            self._start(FlownSegment(kind, t_start, t_start + plan.duration, tid, plan.trajectory,
                                     plan=plan if kind == MAPPING else None))

    def depression(self, t: float, default: float) -> float:
        """The gimbal's depression (rad) at log time ``t``: the mapping plan's schedule, else ``default``."""
        cur = self.current
        dep = None if cur.plan is None else cur.plan.depression_at(np.array([cur.offset + t - cur.t_start]))
        return float(default) if dep is None else float(dep[0])

    @property
    def finished(self) -> bool:
        """Whether the UAV has landed after the whole lawn-mower."""
        return self.landed

    def records(self, t_last: float) -> list[dict[str, Any]]:
        """Every segment flown until ``t_last`` (s), for the truth file (segments cut short end when left)."""
        return [s.to_record(t_last) for s in self.segments if s.t_end > s.t_start and s.t_start <= t_last]

    # ---- internals -------------------------------------------------------------------------
    def _start(self, seg: FlownSegment) -> None:
        self.segments.append(seg)

    def _cut(self, t: float) -> None:
        cur = self.current
        cur.t_end = max(cur.t_start, min(cur.t_end, t))

    def _hop(self, kind: str, t: float, a: FloatArray, b: FloatArray, target: int | None = None) -> FlownSegment:
        if np.linalg.norm(b[:3] - a[:3]) < 1e-3 and abs(b[3] - a[3]) < 1e-3:
            return FlownSegment(kind, t, t, target, None, 0.0, b.copy())
        traj = goto(a[:3], float(a[3]), b[:3], float(b[3]), self.cfg)
        return FlownSegment(kind, t, t + traj.duration, target, traj)

    def _search_point(self) -> FloatArray:
        p, _, _, yaw = self.survey.sample(np.array([self.search_tau]))
        return np.array([p[0, 0], p[0, 1], p[0, 2], yaw[0]])

    def _resume_search(self, t: float, here: FloatArray) -> None:
        if self.search_done:
            self._go_home(t, here)
            return
        if self._left_search:
            self.search_tau = self._rewound(self.search_tau)
            self._resumed_tau = self.search_tau
            self._left_search = False
        self._start(self._hop(TRANSIT, t, here, self._search_point()))

    def _rewound(self, tau: float) -> float:
        """The lawn-mower time (s) ``rewind`` m back along the line flown at ``tau`` (s).

        Bounded below by the line's start and by the previous resume point;
        the distance is measured straight (a survey line is straight), found
        by bisection since it grows monotonically back along the line.
        """
        lo = max(line_start_before(self.survey, tau), self._resumed_tau)
        if self.rewind <= 0 or tau <= lo:
            return tau
        p_tau = self.survey.derivative(np.array([tau]))[0, :3]

        def back(x: float) -> float:
            return float(np.linalg.norm(self.survey.derivative(np.array([x]))[0, :3] - p_tau))

        if back(lo) <= self.rewind:
            return lo
        a, b = lo, tau  # back(a) > rewind >= back(b)
        for _ in range(50):
            m = 0.5 * (a + b)
            a, b = (m, b) if back(m) > self.rewind else (a, m)
        return b

    def _go_home(self, t: float, here: FloatArray) -> None:
        above = np.array([self.home[0], self.home[1], self.altitude, here[3]])
        up = np.array([here[0], here[1], max(here[2], self.altitude), here[3]])
        if up[2] > here[2] + 0.5:
            self._start(self._hop(TRANSIT, t, here, up))
        elif np.hypot(*(here[:2] - above[:2])) > 0.5:
            self._start(self._hop(TRANSIT, t, here, above))
        else:
            self._start(self._hop(LAND, t, here, np.array([self.home[0], self.home[1], 0.0, here[3]])))

    def _next_search_segment(self, t: float, here: FloatArray) -> None:
        """The search segment after the current one ends at ``t`` (s) at ``here``."""
        cur = self.current
        if cur.kind == LAND:
            self.landed = True
            self._start(_hold_segment(HOVER, t, here))
        elif cur.kind == HOVER:
            cur.t_end = math.inf
        elif self.search_done:
            self._go_home(t, here)
        elif cur.kind == SEARCH:
            self.search_tau = self.survey.duration
            self.search_done = True
            self._go_home(t, here)
        else:  # take-off or the hop back: the lawn-mower from where it was left
            sp = self._search_point()
            if np.linalg.norm(sp[:3] - here[:3]) > 0.05:
                self._start(self._hop(TRANSIT, t, here, sp))
            else:
                self._start(FlownSegment(SEARCH, t, t + self.survey.duration - self.search_tau, None,
                                         self.survey, self.search_tau))
