"""The motion supervisor: what the UAV should do as targets change state.

Three motion states (method.md, "Motion"): search (the lawn-mower),
b-cylinder estimation (a circle around one converging target) and mapping
(circles around one converged target). Transitions:

- search -> estimation when a target becomes converging;
- estimation -> mapping when the target under estimation converges;
- estimation -> search when it is deregistered, or when one full
  estimation circle (``estimation_turns`` turns) ends without convergence:
  the target is then dropped as unverified (the decision says
  ``drop_target``; the pipeline drops it from the points tracker);
- mapping -> mapping (the base circle) when the authors' circles end and
  the rangefinder measured the ground under them; mapping -> search when
  mapping (with its base circle, if any) ends.

Ground. With a downward rangefinder in the log (:meth:`observe_ground`,
points from :func:`~pbrcli.motion.ground.ground_point`) the supervisor
raises a b-cylinder's bottom to no lower than ``ground_floor_margin`` below
the coarse ground at the rock before planning its circles (the points
tracker can put it metres underground), and after the circles flies the
base circle ``base_clearance`` above the highest ground measured under them
(:meth:`_mapping_circles_done`). Without one it flies the authors' circles
only, as before.

Several targets: the supervisor keeps every target by id and two FIFO
queues, converged targets (waiting for mapping) and converging ones (waiting
for estimation), in the order they reached that state. The priorities
descend from resuming search, to mapping, to estimation: when a phase ends
the UAV first resumes search (a decision of its own), then, in the same
step, takes the oldest converged target for mapping, else the oldest
converging target for estimation. The target under estimation keeps
precedence: other targets converging meanwhile wait in their queue. A
converged target whose centre lies within ``duplicate_radius`` of a target
this supervisor mapped is not mapped again, whether it waits in the queue or
is the target under estimation (the UAV then resumes search).

When phases end. A simulated flight knows: it calls :meth:`estimation_done`
and :meth:`mapping_done` (``end_detection="reported"``). A replayed log has
no such report, so with ``end_detection="logged"`` (the default) the
supervisor decides from the UAV's logged positions passed to :meth:`step`:

- estimation has ended once the UAV has swept ``estimation_turns * 360``
  degrees around the target's vertical axis (the signed azimuth change,
  accumulated from the phase start), or after ``replay_time_budget`` times
  the planned estimation duration (without a plan: of the nominal circle at
  the search altitude);
- mapping has ended once ``replay_follow_end`` of the planned mapping path
  has been flown within ``follow_tolerance`` and the UAV is within 0.5 m of
  the plan's end point (the fraction alone would end a flight that follows
  the plan before its last tenth), or after the time budget; a target
  without a b-cylinder has no mapping plan and its mapping ends after one
  full sweep around its centre.

A closed-loop simulation that also uses ``"logged"`` gets, by construction,
the decisions its replay will get.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbrcli.config import MotionConfig
from pbrcli.motion.ground import GroundUnderCircle, ground_at_axis, ground_under_circle
from pbrcli.planning.bcylinder import BCylinder
from pbrcli.planning.errors import PlanError
from pbrcli.planning.plans import Plan, plan_base_circle, plan_estimation, plan_mapping

FloatArray = NDArray[np.float64]

SWEEP_TOL = math.radians(1.0)  # a sampled orbit ends a hair short of its full angle
END_RADIUS = 0.5  # m: mapping has reached its end point (the last circle closes on its start)


class MotionState(StrEnum):
    """The UAV's motion state."""

    SEARCH = "search"
    ESTIMATION = "estimation"
    MAPPING = "mapping"


@dataclass(frozen=True)
class MotionDecision:
    """One transition at log time ``t`` (s) from ``from_state`` to ``to_state`` for ``target_id``.

    ``drop_target`` asks the pipeline to drop the target as unverified;
    ``plan`` is the estimation or mapping plan the new state flies (None for
    search, or when no plan could be made: ``reason`` then says why).
    """

    t: float
    from_state: MotionState
    to_state: MotionState
    target_id: int | None
    reason: str
    drop_target: bool = False
    plan: Plan | None = field(default=None, compare=False, repr=False)

    def to_event(self) -> dict[str, Any]:
        """The ``motion`` event of events.jsonl: ``t, kind, from, to, target, reason`` (+ ``dropped``)."""
        ev: dict[str, Any] = {"t": self.t, "kind": "motion", "from": self.from_state.value,
                              "to": self.to_state.value, "target": self.target_id, "reason": self.reason}
        if self.drop_target:
            ev["dropped"] = True
        return ev


class _Phase:
    """Progress of the current estimation or mapping phase, from the logged positions."""

    def __init__(self, t: float, target: int, axis_xy: FloatArray, plan: Plan | None, tolerance: float) -> None:
        self.t0 = t
        self.target = target
        self.axis_xy = axis_xy
        self.plan = plan
        self.sweep = 0.0
        self.last_azimuth: float | None = None
        self.tolerance = tolerance
        self.samples = plan.trajectory.path(0.25) if plan is not None else np.zeros((0, 3))
        self.visited = np.zeros(len(self.samples), dtype=bool)
        self.last_position: FloatArray | None = None

    def observe(self, p: FloatArray) -> None:
        self.last_position = p
        d = p[:2] - self.axis_xy
        if np.hypot(*d) > 1e-6:
            az = math.atan2(d[1], d[0])
            if self.last_azimuth is not None:
                self.sweep += (az - self.last_azimuth + math.pi) % (2 * math.pi) - math.pi
            self.last_azimuth = az
        if len(self.samples):
            self.visited |= np.linalg.norm(self.samples - p[None, :], axis=1) <= self.tolerance

    def at_end(self) -> bool:
        """Whether the last observed position is within END_RADIUS of the plan's final point."""
        return self.last_position is not None and len(self.samples) > 0 and bool(
            np.linalg.norm(self.last_position - self.samples[-1]) <= END_RADIUS)

    @property
    def flown_fraction(self) -> float:
        return float(self.visited.mean()) if len(self.visited) else 0.0


class MotionSupervisor:
    """The motion state machine (module docstring). A pure stage: plain data in, decisions out.

    Parameters
    ----------
    cfg : the motion configuration (limits, circle parameters, replay rules).
    hfov, vfov : the camera's fields of view (rad), for mapping plans and their coverage.
    end_detection : "logged" (replay: phase ends decided from positions) or
        "reported" (a simulated flight calls :meth:`estimation_done` / :meth:`mapping_done`).
    duplicate_radius : converged targets within this of a mapped one are not mapped again (m).
    """

    def __init__(self, cfg: MotionConfig, hfov: float = math.radians(60.0), vfov: float | None = None,
                 end_detection: str = "logged", duplicate_radius: float = 1.0) -> None:
        if end_detection not in ("logged", "reported"):
            raise ValueError(f"end_detection must be 'logged' or 'reported', got {end_detection!r}")
        self.cfg = cfg
        self.hfov = hfov
        self.vfov = vfov
        self.end_detection = end_detection
        self.duplicate_radius = duplicate_radius
        self.state = MotionState.SEARCH
        self.current_target: int | None = None
        self.targets: dict[int, str] = {}
        self.converging_queue: list[int] = []
        self.converged_queue: list[int] = []
        self.mapped: dict[int, FloatArray] = {}
        self.dropped: set[int] = set()
        self.duplicates: dict[int, int] = {}
        self.too_wide: dict[int, float] = {}  # converged targets not mapped: b-cylinder radius (m)
        self.plan: Plan | None = None
        self._phase: _Phase | None = None
        self._uav: FloatArray | None = None
        self._uav_yaw: float | None = None
        self._centres: dict[int, FloatArray] = {}
        self._cylinders: dict[int, BCylinder] = {}
        self._ground: list[FloatArray] = []  # rangefinder ground points (3,) m
        self._ground_array: FloatArray = np.zeros((0, 3))
        self.base_grounds: dict[int, GroundUnderCircle | str] = {}  # mapped target -> its base circle's ground

    # ---- inputs -------------------------------------------------------------------------------
    def _update_targets(self, states: Mapping[int, str]) -> None:
        for tid, st in states.items():
            self.targets[tid] = st
            if tid in self.dropped or tid in self.mapped or tid == self.current_target:
                continue
            if st == "converging":
                if tid not in self.converging_queue and tid not in self.converged_queue:
                    self.converging_queue.append(tid)
            elif st == "converged":
                if tid in self.converging_queue:
                    self.converging_queue.remove(tid)
                if tid not in self.converged_queue:
                    self.converged_queue.append(tid)
            else:  # tracking, deregistered, mapped elsewhere: waits for nothing
                for q in (self.converging_queue, self.converged_queue):
                    if tid in q:
                        q.remove(tid)

    def step(self, t: float, target_states: Mapping[int, str], uav_position: ArrayLike,
             target_centres: Mapping[int, ArrayLike], b_cylinders: Mapping[int, BCylinder] | None = None,
             uav_yaw: float | None = None) -> list[MotionDecision]:
        """Advance to log time ``t`` (s); return the decisions taken, in order.

        ``target_states`` maps target id to its points-tracker state
        (tracking, converging, converged, mapped, deregistered); a target
        absent from it keeps its last state. ``uav_position`` (3,) m is the
        UAV now, ``target_centres`` the targets' point centres (3,) m and
        ``b_cylinders`` their b-cylinders where known (needed to plan
        mapping). ``uav_yaw`` (rad), when given, is the UAV's heading now:
        plans then start at it rather than turning at once towards the target
        (an instant turn would lose the detector's track of it).
        """
        self._uav = np.asarray(uav_position, dtype=float).reshape(3)
        self._uav_yaw = None if uav_yaw is None or not math.isfinite(uav_yaw) else float(uav_yaw)
        for tid, c in target_centres.items():
            self._centres[tid] = np.asarray(c, dtype=float).reshape(3)
        if b_cylinders:
            self._cylinders.update(b_cylinders)
        self._update_targets(target_states)
        out: list[MotionDecision] = []
        if self._phase is not None:
            self._phase.observe(self._uav)
        if self.state is MotionState.ESTIMATION:
            out += self._check_estimation(t)
        elif self.state is MotionState.MAPPING and self.end_detection == "logged":
            out += self._check_mapping(t)
        if self.state is MotionState.SEARCH:
            out += self._next_target(t)
        return out

    def observe_ground(self, point: ArrayLike) -> None:
        """A rangefinder ground point (3,) m (:func:`~pbrcli.motion.ground.ground_point`)."""
        self._ground.append(np.asarray(point, dtype=float).reshape(3))

    def _ground_points(self) -> FloatArray:
        if self._ground:
            self._ground_array = np.vstack([self._ground_array, np.stack(self._ground)])
            self._ground.clear()
        return self._ground_array

    def estimation_done(self, t: float) -> list[MotionDecision]:
        """The flight reports that the estimation circle ended (at log time ``t``)."""
        if self.state is not MotionState.ESTIMATION or self.current_target is None:
            return []
        out = [self._end_estimation_unverified(t)]
        return out + self._next_target(t)

    def mapping_done(self, t: float) -> list[MotionDecision]:
        """The flight reports that mapping ended (at log time ``t``)."""
        if self.state is not MotionState.MAPPING or self.current_target is None:
            return []
        out = [self._mapping_circles_done(t, "mapping ended")]
        return out if self.state is MotionState.MAPPING else out + self._next_target(t)

    # ---- transitions --------------------------------------------------------------------------
    def _go(self, t: float, to: MotionState, target: int | None, reason: str, plan: Plan | None = None,
            drop: bool = False) -> MotionDecision:
        d = MotionDecision(float(t), self.state, to, target, reason, drop, plan)
        self.state = to
        self.plan = plan
        if to is MotionState.SEARCH:
            self.current_target = None
            self._phase = None
        else:
            assert target is not None
            self.current_target = target
            axis = self._axis(target)
            self._phase = _Phase(t, target, axis, plan, self.cfg.follow_tolerance)
            if self._uav is not None:
                self._phase.observe(self._uav)
        return d

    def _axis(self, tid: int) -> FloatArray:
        if tid in self._cylinders:
            return self._cylinders[tid].axis_xy
        return self._centres.get(tid, np.zeros(3))[:2]

    def _check_estimation(self, t: float) -> list[MotionDecision]:
        tid = self.current_target
        assert tid is not None and self._phase is not None
        st = self.targets.get(tid)
        if st == "converged":
            dup = self._is_duplicate(tid)
            if dup is not None:
                # The duplicate rule holds for the target under estimation too: a second target on a
                # rock already mapped (e.g. from a false box beside it) must not be mapped again.
                self.duplicates[tid] = dup
                return [self._go(t, MotionState.SEARCH, tid, f"target converged within "
                                 f"{self.duplicate_radius:g} m of mapped target {dup}: not mapped again")]
            wide = self._refuse_if_too_wide(tid)
            if wide is not None:
                # Dropped, not kept: the rock inside is found again as a target of its own.
                self.dropped.add(tid)
                return [self._go(t, MotionState.SEARCH, tid, f"{wide}: dropped as unverified", drop=True)]
            return [self._start_mapping(t, tid, "target converged")]
        if st in ("deregistered", "mapped"):
            return [self._go(t, MotionState.SEARCH, tid, f"target {st}")]
        if self.end_detection == "logged":
            ph = self._phase
            swept = abs(ph.sweep) >= 2 * math.pi * self.cfg.estimation_turns - SWEEP_TOL
            late = t - ph.t0 >= self.cfg.replay_time_budget * self._estimation_duration(ph)
            if swept or late:
                return [self._end_estimation_unverified(t, "time budget" if late and not swept else "")]
        return []

    def _estimation_duration(self, ph: _Phase) -> float:
        """Planned estimation duration (s); without a plan, the nominal circle at the search altitude.

        Nominal: ``turns`` turns of radius ``search_altitude / tan(gamma_0)``
        at ``v_max`` (94 s at the defaults).
        """
        if ph.plan is not None:
            return ph.plan.duration
        radius = self.cfg.search_altitude / math.tan(math.radians(self.cfg.gamma0_deg))
        return 2 * math.pi * radius * self.cfg.estimation_turns / self.cfg.v_max

    def _end_estimation_unverified(self, t: float, why: str = "") -> MotionDecision:
        tid = self.current_target
        if tid is not None:
            self.dropped.add(tid)
        turns = self.cfg.estimation_turns
        reason = f"{turns:g} estimation circle(s) ended without convergence: dropped as unverified"
        if why:
            reason += f" ({why})"
        return self._go(t, MotionState.SEARCH, tid, reason, drop=True)

    def _check_mapping(self, t: float) -> list[MotionDecision]:
        ph = self._phase
        assert ph is not None
        if ph.plan is not None:
            if ph.flown_fraction >= self.cfg.replay_follow_end and ph.at_end():
                return [self._mapping_circles_done(t, f"{ph.flown_fraction:.0%} of the {ph.plan.kind} path flown, "
                                                      "end reached")]
            if t - ph.t0 >= self.cfg.replay_time_budget * ph.plan.duration:
                return [self._mapping_circles_done(t, f"{ph.plan.kind} time budget passed")]
        elif abs(ph.sweep) >= 2 * math.pi - SWEEP_TOL:
            return [self._end_mapping(t, "one full circle around the target (no mapping plan)")]
        return []

    def _mapping_circles_done(self, t: float, reason: str) -> MotionDecision:
        """The authors' circles ended: fly the base circle where the ground under it was measured, else end.

        The base circle comes last here (with a ground known beforehand
        :func:`~pbrcli.planning.plans.plan_mapping` flies it first): the
        rangefinder readings taken on the circles, which have its radius,
        give the ground under it (:func:`~pbrcli.motion.ground.ground_under_circle`).
        """
        tid = self.current_target
        assert tid is not None
        plan = self.plan
        cyl = self._cylinders.get(tid)
        if not self.cfg.base_circle or plan is None or plan.kind != "mapping" or cyl is None or self._uav is None:
            return self._end_mapping(t, reason)
        ground = ground_under_circle(self._ground_points(), cyl.axis_xy, cyl.radius + self.cfg.r_m,
                                     self.cfg.ground_band, self.cfg.ground_min_readings,
                                     self.cfg.ground_min_coverage_deg)
        self.base_grounds[tid] = ground
        if isinstance(ground, str):
            return self._end_mapping(t, f"{reason}; no base circle: {ground}")
        try:
            base = plan_base_circle(cyl, self._uav, self.cfg, ground.z, target_id=tid, uav_yaw=self._uav_yaw,
                                    t_start=t)
        except PlanError as exc:
            return self._end_mapping(t, f"{reason}; no base circle: {exc.message}")
        return self._go(t, MotionState.MAPPING, tid, f"{reason}; base circle over the {ground.describe()}", base)

    def _end_mapping(self, t: float, reason: str) -> MotionDecision:
        tid = self.current_target
        assert tid is not None
        self.mapped[tid] = self._centres.get(tid, np.full(3, np.nan))
        return self._go(t, MotionState.SEARCH, tid, reason)

    def _floored(self, tid: int, cyl: BCylinder) -> tuple[BCylinder, str]:
        """The b-cylinder with its bottom raised to the coarse ground less the margin, and what was done.

        Raised only where the rangefinder gave a ground round the rock
        (:func:`~pbrcli.motion.ground.ground_at_axis`) and the bottom lies
        lower than ``ground_floor_margin`` below it.
        """
        ground = ground_at_axis(self._ground_points(), cyl.axis_xy, cyl.radius + 0.5, self.cfg.ground_floor_radius,
                                self.cfg.ground_min_readings)
        if ground is None:
            return cyl, ""
        floor = ground.z - self.cfg.ground_floor_margin
        if cyl.z_min >= floor or floor >= cyl.z_max:
            return cyl, ""
        raised = dataclasses.replace(cyl, z_min=floor)
        return raised, f" (b-cylinder bottom raised from {cyl.z_min:.2f} to {floor:.2f} m: {ground.describe()})"

    def _start_mapping(self, t: float, tid: int, reason: str) -> MotionDecision:
        plan = None
        cyl = self._cylinders.get(tid)
        if cyl is not None and self._uav is not None:
            cyl, why = self._floored(tid, cyl)
            reason += why
            try:
                plan = plan_mapping(cyl, self._uav, self.cfg, self.hfov, self.vfov, target_id=tid, t_start=t,
                                    uav_yaw=self._uav_yaw)
            except PlanError as exc:
                reason += f" (no mapping plan: {exc.message})"
        else:
            reason += " (no b-cylinder: no mapping plan)"
        return self._go(t, MotionState.MAPPING, tid, reason, plan)

    def _refuse_if_too_wide(self, tid: int) -> str | None:
        """Refuse a converged target too wide to map: record it in :attr:`too_wide` and say why (None: map it).

        A b-cylinder wider than ``max_mapping_radius`` holds no single rock:
        the target's points spread over a rock and what lies around it
        (blender_field seed 1: a radius of 4.87 m beside a 0.9 m rock, whose
        circles would fly 6.4 m out and whose crop held 9 M points).
        """
        cyl = self._cylinders.get(tid)
        if cyl is None or cyl.radius <= self.cfg.max_mapping_radius:
            return None
        self.too_wide[tid] = cyl.radius
        return (f"target converged, but its b-cylinder radius {cyl.radius:.2f} m is more than "
                f"motion.max_mapping_radius = {self.cfg.max_mapping_radius:g} m: not mapped")

    def _is_duplicate(self, tid: int) -> int | None:
        c = self._centres.get(tid)
        if c is None:
            return None
        for other, oc in self.mapped.items():
            if other != tid and np.all(np.isfinite(oc)) and np.linalg.norm(c - oc) <= self.duplicate_radius:
                return other
        return None

    def _next_target(self, t: float) -> list[MotionDecision]:
        while self.converged_queue:
            tid = self.converged_queue.pop(0)
            dup = self._is_duplicate(tid)
            if dup is not None:
                self.duplicates[tid] = dup
                continue
            if self._refuse_if_too_wide(tid) is not None:
                continue
            return [self._start_mapping(t, tid, "target converged")]
        while self.converging_queue:
            tid = self.converging_queue.pop(0)
            plan = None
            reason = "target converging"
            c = self._centres.get(tid)
            if c is not None and self._uav is not None:
                try:
                    plan = plan_estimation(c, self._uav, self.cfg, target_id=tid, t_start=t, uav_yaw=self._uav_yaw)
                except PlanError as exc:
                    reason += f" (no estimation plan: {exc.message})"
            return [self._go(t, MotionState.ESTIMATION, tid, reason, plan)]
        return []
