"""Did the flight fly the plan? The follow check of a replay.

A planned path is sampled every 0.1 m of arc length; a sample counts as flown
when some point of the flown path (the logged positions joined by straight
pieces, densified to 0.1 m) lies within ``tolerance`` of it. The report is
the fraction of samples flown: 1 when the whole plan was flown within the
tolerance, 0 when none of it was.

:func:`phase_report` compares one estimation or mapping phase with the log:
the follow fraction, the azimuth swept around the target, and how many of the
planned circles were flown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from pbrcli.planning.minsnap import Trajectory
from pbrcli.planning.plans import Plan

FloatArray = NDArray[np.float64]

SAMPLE_SPACING = 0.1  # m between path samples


def resample_polyline(points: ArrayLike, spacing: float = SAMPLE_SPACING) -> FloatArray:
    """Points (M, 3) every ``spacing`` m along the polyline through the (N, 3) points (all kept)."""
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(p) < 2:
        return p
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] <= 0:
        return p[:1]
    n = max(2, int(math.ceil(arc[-1] / spacing)) + 1)
    target = np.union1d(np.linspace(0.0, arc[-1], n), arc)
    return np.column_stack([np.interp(target, arc, p[:, d]) for d in range(3)])


def flown_mask(planned: Trajectory | ArrayLike, flown: ArrayLike, tolerance: float = 2.0) -> NDArray[np.bool_]:
    """For every sample of the planned path (see :func:`planned_samples`), whether it was flown within ``tolerance`` m."""
    plan = planned_samples(planned)
    fl = resample_polyline(flown)
    if len(fl) == 0 or len(plan) == 0:
        return np.zeros(len(plan), dtype=bool)
    dist, _ = cKDTree(fl).query(plan, distance_upper_bound=tolerance)
    out: NDArray[np.bool_] = np.isfinite(dist) & (dist <= tolerance)
    return out


def planned_samples(planned: Trajectory | ArrayLike) -> FloatArray:
    """The planned path (a :class:`Trajectory` or (N, 3) key points) sampled every 0.1 m."""
    if isinstance(planned, Trajectory):
        return planned.path(SAMPLE_SPACING)
    return resample_polyline(planned)


def follow_report(planned: Trajectory | ArrayLike, flown: ArrayLike, tolerance: float = 2.0) -> float:
    """Fraction in [0, 1] of the planned path (Trajectory or (N, 3) path, m) flown within ``tolerance`` m.

    ``flown`` is the (M, 3) logged positions (m) in time order.
    """
    mask = flown_mask(planned, flown, tolerance)
    return float(mask.mean()) if len(mask) else 0.0


@dataclass(frozen=True)
class PhaseReport:
    """What the log shows was flown during one estimation or mapping phase.

    ``follow_fraction``: of the planned path flown within the tolerance;
    ``swept_deg``: azimuth swept around the target's vertical axis (signed
    total, absolute value, degrees); ``circles_planned`` / ``circles_flown``:
    the plan's circles (estimation: 1) and how many of them the log flew
    (a circle counts when logged positions within the tolerance of it cover
    at least 90 % of its 10-degree azimuth bins).
    """

    kind: str
    target_id: int | None
    t_start: float
    t_end: float
    follow_fraction: float
    swept_deg: float
    circles_planned: int
    circles_flown: int

    def to_dict(self) -> dict[str, Any]:
        """The report as plain JSON-ready values."""
        return {"kind": self.kind, "target": self.target_id, "t_start": self.t_start, "t_end": self.t_end,
                "follow_fraction": self.follow_fraction, "swept_deg": self.swept_deg,
                "circles_planned": self.circles_planned, "circles_flown": self.circles_flown}


CIRCLE_BINS = 36
CIRCLE_MIN_BINS = 0.9


def _circles(plan: Plan) -> tuple[FloatArray, float, FloatArray]:
    """(axis (2,), radius, heights (K,)) of the plan's circles (its key points after the approach)."""
    if plan.b_cylinder is not None:
        axis = plan.b_cylinder.axis_xy
    elif plan.centre is not None:
        axis = np.asarray(plan.centre, dtype=float)[:2]
    else:
        raise ValueError("a survey plan has no circles")
    kp = plan.keypoints[1:]
    radius = float(np.median(np.hypot(kp[:, 0] - axis[0], kp[:, 1] - axis[1])))
    heights = np.unique(np.round(kp[:, 2], 3))
    return axis, radius, heights


def phase_report(plan: Plan, times: ArrayLike, positions: ArrayLike, t_end: float,
                 tolerance: float = 2.0) -> PhaseReport:
    """Compare an estimation or mapping ``plan`` with the logged (M,) times (s) and (M, 3) positions (m).

    Only positions with ``plan.t_start <= t <= t_end`` count (the phase as
    the supervisor decided it).
    """
    t = np.asarray(times, dtype=float).reshape(-1)
    p = np.asarray(positions, dtype=float).reshape(-1, 3)
    sel = (t >= plan.t_start) & (t <= t_end)
    p = p[sel]
    axis, radius, heights = _circles(plan)
    frac = follow_report(plan.trajectory, p, tolerance) if len(p) else 0.0
    swept = 0.0
    flown = 0
    if len(p):
        d = p[:, :2] - axis
        az = np.arctan2(d[:, 1], d[:, 0])
        far = np.hypot(d[:, 0], d[:, 1]) > 1e-6
        if np.count_nonzero(far) > 1:
            unwrapped = np.unwrap(az[far])
            swept = abs(float(np.degrees(unwrapped[-1] - unwrapped[0])))
        ring = np.abs(np.hypot(d[:, 0], d[:, 1]) - radius) <= tolerance
        bins = ((az % (2 * math.pi)) / (2 * math.pi) * CIRCLE_BINS).astype(int) % CIRCLE_BINS
        for z in heights:
            on = ring & (np.abs(p[:, 2] - z) <= tolerance)
            if len(np.unique(bins[on])) >= CIRCLE_MIN_BINS * CIRCLE_BINS:
                flown += 1
    return PhaseReport(plan.kind, plan.target_id, float(plan.t_start), float(t_end), frac, swept, len(heights),
                       flown)
