"""Wiring the motion supervisor into replay: target states in, motion decisions and plans out.

After every tracking iteration (a frame or a timer tick) the replay tells the
:class:`~pbrcli.motion.supervisor.MotionSupervisor` the targets' states,
centres and (for converging and converged targets) b-cylinders, and the UAV's
latest logged position. Each decision becomes a ``motion`` event; a decision
that drops a target as unverified is passed to the points tracker
(``PointsTracker.drop``), and a target the supervisor found to be a second
one on a rock it mapped is deregistered as that one's duplicate
(``PointsTracker.mark_duplicate``); a decision that carries a plan has it saved as
``RUN/plans/<id>/<kind>.json`` and a ``plan`` event. The points tracker
generates new targets only while the supervisor is in ``search``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.config import Config

FloatArray = NDArray[np.float64]
Event = dict[str, Any]

_CYLINDER_STATES = ("converging", "converged")


def plan_record(plan: Any) -> dict[str, Any]:
    """A supervisor :class:`~pbrcli.planning.plans.Plan` as plan.json content.

    Keys: ``kind``, ``target_id``, ``t_start`` (s, log time), ``duration``
    (s), ``keypoints`` (N, 4: x, y, z m, yaw rad), ``trajectory`` (``breaks``
    s and ``coeffs`` of the minimum-snap pieces, with the limits it was
    scaled to), ``b_cylinder``, ``coverage``, ``n_circles``.
    """
    tr = plan.trajectory
    return {
        "kind": plan.kind,
        "target_id": plan.target_id,
        "t_start": plan.t_start,
        "duration": float(plan.duration),
        "keypoints": np.asarray(plan.keypoints, dtype=float).tolist(),
        "centre": None if plan.centre is None else np.asarray(plan.centre, dtype=float).tolist(),
        "trajectory": {"breaks": np.asarray(tr.breaks).tolist(), "coeffs": np.asarray(tr.coeffs).tolist(),
                       "v_max": tr.v_max, "a_max": tr.a_max, "yaw_rate_max": tr.yaw_rate_max,
                       "max_speed": tr.max_speed, "max_acceleration": tr.max_acceleration},
        "b_cylinder": None if plan.b_cylinder is None else plan.b_cylinder.to_dict(),
        "coverage": None if plan.coverage is None else plan.coverage.to_dict(),
        "n_circles": plan.n_circles,
    }


class MotionLink:
    """The replay's side of the motion supervisor (see the module docstring).

    Parameters
    ----------
    supervisor : MotionSupervisor
    plan_sink : callable, optional
        ``(target_id, kind, record) -> relative file name`` saving a plan.
    """

    def __init__(self, supervisor: Any, plan_sink: Callable[[int, str, Mapping[str, Any]], str] | None = None
                 ) -> None:
        self.supervisor = supervisor
        self.plan_sink = plan_sink
        self.decisions: list[Any] = []
        self._cylinders: dict[int, Any] = {}

    @property
    def searching(self) -> bool:
        """Whether the UAV is in its search state (new targets may be generated)."""
        return str(getattr(self.supervisor.state, "value", self.supervisor.state)) == "search"

    def step(self, t: float, targets: Mapping[int, Any], changed: set[int], uav_position: FloatArray | None,
             points: Any, uav_yaw: float | None = None) -> list[Event]:
        """Feed the supervisor at log time ``t`` (s); return the events of its decisions (and of drops).

        ``uav_position`` (3,) m and ``uav_yaw`` (rad) are the latest logged pose's.
        """
        from pbrcli.planning.bcylinder import fit_b_cylinder
        from pbrcli.planning.errors import PlanError

        if uav_position is None:
            return []
        if not changed and self.searching:
            # in search the supervisor reacts only to target state changes: skip the call
            return []
        states: dict[int, str] = {}
        centres: dict[int, FloatArray] = {}
        for tid, tg in targets.items():
            states[tid] = str(getattr(tg.state, "value", tg.state))
            centres[tid] = tg.centre
            if tid in changed and states[tid] in _CYLINDER_STATES:
                try:
                    self._cylinders[tid] = fit_b_cylinder(tg.points)
                except PlanError:
                    self._cylinders.pop(tid, None)
        for tid in changed:
            if tid not in targets:
                states[tid] = "deregistered"  # removed from the live targets this iteration
        cyl = {tid: c for tid, c in self._cylinders.items() if tid in targets}
        events: list[Event] = []
        for d in self.supervisor.step(t, states, uav_position, centres, cyl, uav_yaw):
            self.decisions.append(d)
            events.append(d.to_event())
            if d.plan is not None and d.target_id is not None and self.plan_sink is not None:
                rel = self.plan_sink(int(d.target_id), str(d.plan.kind), plan_record(d.plan))
                events.append({"t": d.t, "kind": "plan", "target": d.target_id, "plan_kind": d.plan.kind,
                               "file": rel})
            if d.drop_target and d.target_id is not None and d.target_id in points.targets:
                events.extend(_as_dicts(points.drop(int(d.target_id), d.t, "unverified")))
        # The supervisor maps a rock once; a second target on it (converged within
        # duplicate_radius of one it mapped) is deregistered as that one's duplicate, or
        # reconstruct and the report would take it for a rock of its own.
        for tid, of in self.supervisor.duplicates.items():
            if tid in points.targets:
                events.extend(_as_dicts(points.mark_duplicate(int(tid), int(of), t)))
        return events


def _as_dicts(evs: list[Any]) -> list[Event]:
    from pbrcli.pipeline.replay import target_event_dict

    return [target_event_dict(e) for e in evs]


def build_supervisor(cfg: Config, camera: Any) -> Any:
    """A MotionSupervisor for replay: phase ends decided from the logged positions.

    Fields of view from the camera model (rad): ``hfov = 2 atan(w / 2 fx)``,
    ``vfov = 2 atan(h / 2 fy)``.
    """
    from pbrcli.motion.supervisor import MotionSupervisor

    hfov = 2.0 * math.atan2(camera.width / 2.0, camera.fx)
    return MotionSupervisor(cfg.motion, hfov=hfov, vfov=camera.vfov, end_detection="logged",
                            duplicate_radius=cfg.points.duplicate_radius)
