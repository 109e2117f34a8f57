"""Pose at an arbitrary stamp: linear in position, slerp in rotation.

The pose stream of a flight controller comes at 10 to 50 Hz; images and
detections come at their own stamps. Taking the nearest pose would cost up to
half a period of motion (5 cm at 1 m/s and 10 Hz), so poses are interpolated.
A stamp outside the stream or inside a gap longer than ``max_gap_s`` has no
pose.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


class PoseInterpolator:
    """Interpolates a time-ordered pose stream; stamps in seconds of log time.

    ``positions`` is (N, 3) metres, ``quaternions`` (N, 4) x, y, z, w. Poses
    can be appended as they stream in (:meth:`append`); only the pair around
    a query is used, so the stream may be trimmed (:meth:`forget_before`).
    """

    def __init__(self, max_gap_s: float) -> None:
        self.max_gap_s = max_gap_s
        self._t: list[float] = []
        self._p: list[FloatArray] = []
        self._q: list[FloatArray] = []

    def __len__(self) -> int:
        return len(self._t)

    @property
    def first_stamp(self) -> float | None:
        return self._t[0] if self._t else None

    @property
    def last_stamp(self) -> float | None:
        return self._t[-1] if self._t else None

    def append(self, t: float, position: Sequence[float] | FloatArray, q_xyzw: Sequence[float] | FloatArray) -> bool:
        """Add one pose. Returns False (and ignores it) when it is not finite, its
        quaternion has no norm (or one that overflows), or its stamp does not increase."""
        p = np.asarray(position, dtype=float)
        q = np.asarray(q_xyzw, dtype=float)
        n = float(np.linalg.norm(q))
        # an overflowing norm (components near 1e308) would normalise to zeros: no rotation at all
        if not (np.isfinite(t) and np.all(np.isfinite(p)) and np.all(np.isfinite(q)) and 1e-9 < n < np.inf):
            return False
        if self._t and t <= self._t[-1]:
            return False
        q = q / n
        if self._q and float(np.dot(q, self._q[-1])) < 0:
            q = -q  # keep the sign continuous so slerp takes the short way
        self._t.append(float(t))
        self._p.append(p)
        self._q.append(q)
        return True

    def forget_before(self, t: float) -> None:
        """Drop poses no longer needed for stamps at or after ``t`` (keeps one before)."""
        i = bisect.bisect_right(self._t, t) - 1
        if i > 0:
            del self._t[:i], self._p[:i], self._q[:i]

    def at(self, t: float) -> tuple[FloatArray, FloatArray] | None:
        """Position (3,) and quaternion (4,) at stamp ``t``, or None when it has no pose."""
        ts = self._t
        if not ts or not np.isfinite(t) or t < ts[0] or t > ts[-1]:
            return None
        j = bisect.bisect_left(ts, t)
        if ts[j] == t:
            return self._p[j].copy(), self._q[j].copy()
        i = j - 1
        dt = ts[j] - ts[i]
        if dt > self.max_gap_s:
            return None
        a = (t - ts[i]) / dt
        p = (1 - a) * self._p[i] + a * self._p[j]
        return p, slerp(self._q[i], self._q[j], a)


def slerp(q0: ArrayLike, q1: ArrayLike, s: ArrayLike) -> FloatArray:
    """Spherical linear interpolation of unit quaternions x, y, z, w at fractions ``s`` in [0, 1].

    ``q(s) = sin((1 - s) theta) / sin(theta) q0 + sin(s theta) / sin(theta) q1``
    with ``cos(theta) = |q0 . q1|`` (``q1`` negated when the dot product is
    negative: the short way); linear, then renormalised, when theta is below
    1e-6 rad, where ``sin(theta)`` would divide by nearly zero. Quaternions
    are (4,) or (N, 4), fractions a scalar or (N,); the result has the shape
    of the quaternions.
    """
    a0, a1 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
    single = a0.ndim == 1
    a0, a1 = a0.reshape(-1, 4), a1.reshape(-1, 4)
    f = np.broadcast_to(np.asarray(s, dtype=float).reshape(-1), (len(a0),))[:, None]
    d = np.sum(a0 * a1, axis=1)
    a1 = np.where((d < 0)[:, None], -a1, a1)
    theta = np.arccos(np.clip(np.abs(d), 0.0, 1.0))[:, None]
    small = theta < 1e-6
    sin_t = np.where(small, 1.0, np.sin(theta))
    w0 = np.where(small, 1.0 - f, np.sin((1.0 - f) * theta) / sin_t)
    w1 = np.where(small, f, np.sin(f * theta) / sin_t)
    out = w0 * a0 + w1 * a1
    out = out / np.linalg.norm(out, axis=1, keepdims=True)
    return np.asarray(out[0] if single else out)
