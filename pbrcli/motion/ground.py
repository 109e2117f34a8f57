"""The ground under the UAV, from a downward rangefinder, and the ground under a mapping circle.

A rangefinder fixed to the body and looking along its ``-z`` axis (down
when the UAV is level) measures the distance ``r`` to what lies under the
UAV. With the body pose (position ``p``, rotation ``R``) the point it hit
is ``p + r R (0, 0, -1)``, in the pose's frame (local ENU). The points are
in the estimator's frame, as the poses are: their heights are what the
flight controller must keep clear of, whatever the estimator's drift.

Before the mapping circles, :func:`ground_at_axis` gives a coarse ground
height at the rock from the readings around it (mostly the estimation
circle's, 15 m out): a plane fitted to them, read at the axis. It is a
floor for the b-cylinder's bottom, which the points tracker can put metres
underground (its points spread along the viewing rays): mapping circles
planned from such a bottom fly through the terrain.

The base circle (docs/planning.md) flies low round a rock; its height needs
the highest ground under it. :func:`ground_under_circle` takes it from the
rangefinder points gathered while the UAV flew the authors' mapping circles,
which have the same radius: the points within ``band`` of the circle's
radius, in azimuth bins of ``BIN_DEG``; the highest bin median is the
ground (a median, so that one reading off the rock's flank or one outlier
does not lift the circle; the highest bin, so that on a slope the circle
clears the uphill side).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbrcli.data import RangeReading

FloatArray = NDArray[np.float64]

#: Width (deg) of the azimuth bins round the circle.
BIN_DEG = 10.0


def body_down(q_xyzw: ArrayLike) -> FloatArray:
    """The body's ``-z`` axis in the world (3,), for the unit quaternion x, y, z, w: ``-R(q)[:, 2]``."""
    x, y, z, w = (float(v) for v in np.asarray(q_xyzw, dtype=float).reshape(4))
    return -np.array([2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)])


def ground_point(position: ArrayLike, q_xyzw: ArrayLike, reading: RangeReading) -> FloatArray | None:
    """The point (3,) m a body-fixed downward rangefinder hit: ``p + r R(q) (0, 0, -1)``; None if not valid."""
    if not reading.valid:
        return None
    return np.asarray(position, dtype=float).reshape(3) + reading.range * body_down(q_xyzw)


@dataclass(frozen=True)
class GroundUnderCircle:
    """The highest ground (m) under a circle, and what it rests on."""

    z: float
    readings: int
    coverage_deg: float

    def describe(self) -> str:
        return (f"ground z = {self.z:.2f} m from {self.readings} rangefinder readings "
                f"on {self.coverage_deg:.0f} deg of the circle")


@dataclass(frozen=True)
class GroundAtAxis:
    """The ground height (m) at a rock's axis from a plane through the readings round it."""

    z: float
    readings: int
    rms: float  # m, of the plane's inliers

    def describe(self) -> str:
        return f"ground ~ {self.z:.2f} m at the axis from {self.readings} rangefinder readings (rms {self.rms:.2f} m)"


def ground_at_axis(points: ArrayLike, axis_xy: ArrayLike, inner: float, outer: float,
                   min_readings: int) -> GroundAtAxis | None:
    """The ground at ``axis_xy`` from the points between ``inner`` and ``outer`` m of it, or None.

    A least-squares plane ``z = a + b dx + c dy`` (``dx, dy`` from the axis),
    refitted (up to three times) without the points more than three robust
    deviations (1.4826 MAD) from the median residual; the result is ``a``. None with fewer than
    ``min_readings`` points or when they do not surround the axis (the
    plane's normal equations singular: points on one line).
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    d = pts[:, :2] - np.asarray(axis_xy, dtype=float).reshape(2)
    r = np.hypot(d[:, 0], d[:, 1])
    keep = (r >= inner) & (r <= outer)
    if int(keep.sum()) < min_readings:
        return None
    A = np.column_stack([np.ones(int(keep.sum())), d[keep]])
    z = pts[keep, 2]
    if np.linalg.cond(A.T @ A) > 1e8:
        return None
    inl = np.ones(len(z), dtype=bool)
    for _ in range(3):  # a few outliers (other rocks' tops) pull the first fit: refit on the inliers
        coef = np.linalg.lstsq(A[inl], z[inl], rcond=None)[0]
        res = z - A @ coef
        med = float(np.median(res[inl]))
        mad = 1.4826 * float(np.median(np.abs(res[inl] - med)))
        new = np.abs(res - med) <= 3.0 * max(mad, 1e-3)
        if int(new.sum()) < min_readings or np.array_equal(new, inl):
            break
        inl = new
    coef = np.linalg.lstsq(A[inl], z[inl], rcond=None)[0]
    res = z[inl] - A[inl] @ coef
    return GroundAtAxis(float(coef[0]), int(inl.sum()), float(np.sqrt(np.mean(res ** 2))))


def ground_under_circle(points: ArrayLike, axis_xy: ArrayLike, radius: float, band: float,
                        min_readings: int, min_coverage_deg: float) -> GroundUnderCircle | str:
    """The highest ground under the circle of ``radius`` m round ``axis_xy``, or why it is not known.

    ``points`` (N, 3) m are rangefinder ground points; those whose
    horizontal distance from the axis is within ``band`` m of ``radius``
    count. Their azimuths fall in bins of :data:`BIN_DEG`; the result is the
    highest bin median. Not known (a string saying why) with fewer than
    ``min_readings`` points or bins covering less than ``min_coverage_deg``.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(pts) == 0:
        return "no rangefinder readings"
    d = pts[:, :2] - np.asarray(axis_xy, dtype=float).reshape(2)
    near = np.abs(np.hypot(d[:, 0], d[:, 1]) - radius) <= band
    if int(near.sum()) < min_readings:
        return (f"{int(near.sum())} rangefinder readings within {band:g} m of the circle "
                f"(at least {min_readings} needed)")
    az = np.degrees(np.arctan2(d[near, 1], d[near, 0])) % 360.0
    bins = np.minimum((az // BIN_DEG).astype(int), int(360 / BIN_DEG) - 1)
    z = pts[near, 2]
    occupied = np.unique(bins)
    coverage = len(occupied) * BIN_DEG
    if coverage < min_coverage_deg:
        return f"rangefinder readings on {coverage:.0f} deg of the circle (at least {min_coverage_deg:g} needed)"
    top = max(float(np.median(z[bins == b])) for b in occupied)
    return GroundUnderCircle(top, int(near.sum()), float(coverage))

