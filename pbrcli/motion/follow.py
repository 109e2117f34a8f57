"""Did the flight fly the plan? The follow check of a replay.

A planned path is sampled every 0.1 m of arc length; a sample counts as flown
when some point of the flown path (the logged positions joined by straight
pieces, densified to 0.1 m) lies within ``tolerance`` of it. The report is
the fraction of samples flown: 1 when the whole plan was flown within the
tolerance, 0 when none of it was.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from pbrcli.planning.minsnap import Trajectory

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
