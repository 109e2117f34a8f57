"""Targets of 3D points tracking, their states, and the statistics of their point clouds.

A target is one candidate rock: a cloud of m 3D points (a particle filter)
that the bounding boxes of successive keyframes shrink onto the rock. Its
cloud is summarised as one 3D Gaussian N(c, S) (mean and covariance of the
points); the differential entropy of that Gaussian says how compact the cloud
is, and the Kullback-Leibler divergence between two successive Gaussians how
much an update still changed it. ``docs/points-tracking.md`` tells the whole
algorithm.
"""

from __future__ import annotations

import enum
import math
from array import array
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Dimension k of the point Gaussian.
K_DIM = 3
_ENTROPY_CONST = 0.5 * K_DIM + 0.5 * K_DIM * math.log(2.0 * math.pi)


class TargetState(enum.StrEnum):
    """The life of a target (method.md, "Target states").

    tracking -> converging (entropy below h_c) -> converged (KLD below its
    threshold for N_KLD keyframe updates) -> mapped (reconstructed; kept
    forever). A target that is not converged and goes unseen too long, or is
    dropped by the motion supervisor, becomes deregistered.
    """

    TRACKING = "tracking"
    CONVERGING = "converging"
    CONVERGED = "converged"
    MAPPED = "mapped"
    DEREGISTERED = "deregistered"


def gaussian_of(points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Mean (3,) and covariance (3, 3) of (m, 3) points (m), the unbiased 1/(m-1) estimate.

    Parameters
    ----------
    points : (m, 3) float64, m >= 2.

    Returns
    -------
    mean : (3,) ``c = 1/m sum p_i``.
    cov : (3, 3) ``S = 1/(m-1) sum (p_i - c)(p_i - c)^T`` (m^2).
    """
    m = points.shape[0]
    # on the (3, m) transpose: contiguous rows for a Fortran-ordered cloud
    rows = points.T
    mean = rows.sum(axis=1) / m
    x, y, z = rows - mean[:, None]
    # the six distinct products as dot products: half the time of a (3, m) @ (m, 3) matmul at m = 2000
    xx, xy, xz, yy, yz, zz = (float(a @ b) for a, b in ((x, x), (x, y), (x, z), (y, y), (y, z), (z, z)))
    n = max(m - 1, 1)
    cov = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]) / n
    return mean, cov


def _det_inv3(cov: FloatArray) -> tuple[float, list[list[float]] | None]:
    """Determinant of a 3x3 matrix and its inverse (None when the determinant is not positive).

    Closed-form cofactors on Python floats: for a 3x3 matrix this is several
    times faster than the LAPACK round trips of ``slogdet`` and ``solve``.
    """
    (a, b, c), (d, e, f), (g, h, i) = cov.tolist()
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A + b * B + c * C
    if not det > 0.0:
        return det, None
    r = 1.0 / det
    inv = [[A * r, (c * h - b * i) * r, (b * f - c * e) * r],
           [B * r, (a * i - c * g) * r, (c * d - a * f) * r],
           [C * r, (b * g - a * h) * r, (a * e - b * d) * r]]
    return det, inv


def differential_entropy(cov: FloatArray) -> float:
    """Differential entropy (nats) of a 3D Gaussian with covariance ``cov`` (m^2).

    ``h = k/2 + (k/2) ln(2 pi) + (1/2) ln|S|`` with k = 3. Lower is a more
    compact cloud; -inf for a singular (or not positive definite) covariance.
    """
    det, _ = _det_inv3(cov)
    return _ENTROPY_CONST + 0.5 * math.log(det) if det > 0.0 else -math.inf


def gaussian_kld(mean_new: FloatArray, cov_new: FloatArray, mean_old: FloatArray, cov_old: FloatArray) -> float:
    """KL divergence ``KLD(N_new || N_old)`` (nats) between two 3D Gaussians.

    ``1/2 (tr(S_old^-1 S_new) + (m_old - m_new)^T S_old^-1 (m_old - m_new) - k
    + ln(|S_old| / |S_new|))`` with k = 3; means in m, covariances in m^2.
    Returns +inf when either covariance is singular (the divergence is then
    undefined, and a collapsed cloud must not count as settled).
    """
    det_old, inv = _det_inv3(cov_old)
    det_new, _ = _det_inv3(cov_new)
    if inv is None or not det_new > 0.0:
        return math.inf
    sn = cov_new.tolist()
    dm = [float(x) for x in (mean_old - mean_new)]
    trace = sum(inv[r][c] * sn[c][r] for r in range(3) for c in range(3))
    maha = sum(dm[r] * inv[r][c] * dm[c] for r in range(3) for c in range(3))
    return 0.5 * (trace + maha - K_DIM + math.log(det_old / det_new))


Observation = tuple[float, tuple[float, float, float, float], int]


class ObservationLog:
    """The accepted associations of a target, ``(t, box, track_id)`` each, stored flat.

    ``t`` log time (s), ``box`` (xmin, ymin, xmax, ymax) undistorted px,
    ``track_id`` the SORT id. Kept in two typed arrays (five float64 and one
    int64 per observation, 48 bytes) rather than a list of tuples (about
    290 bytes each): a target seen on every frame of a long log would
    otherwise grow the replay's memory with the log's length. Reads back as
    a sequence of plain tuples.
    """

    __slots__ = ("_ids", "_values")

    def __init__(self) -> None:
        self._values = array("d")
        self._ids = array("q")

    def append(self, observation: Observation) -> None:
        """Add one ``(t, (xmin, ymin, xmax, ymax), track_id)``."""
        t, (x0, y0, x1, y1), track_id = observation
        self._values.extend((t, x0, y0, x1, y1))
        self._ids.append(track_id)

    def __len__(self) -> int:
        return len(self._ids)

    def __getitem__(self, i: int) -> Observation:
        n = len(self._ids)
        if not -n <= i < n:
            raise IndexError("observation index out of range")
        i %= n
        t, x0, y0, x1, y1 = self._values[5 * i:5 * i + 5]
        return t, (x0, y0, x1, y1), self._ids[i]

    def __iter__(self) -> Iterator[Observation]:
        v = self._values
        for i, track_id in enumerate(self._ids):
            yield v[5 * i], (v[5 * i + 1], v[5 * i + 2], v[5 * i + 3], v[5 * i + 4]), track_id


@dataclass
class Target:
    """One candidate rock: its m points and what the tracker knows of it.

    Attributes
    ----------
    id : 1, 2, ... in creation order.
    state : the current :class:`TargetState`.
    points : (m, 3) float64 world (local ENU) points, m.
    centre, covariance : the Gaussian of the points (m, m^2).
    entropy : differential entropy of that Gaussian (nats).
    kld : KLD of the last update's Gaussian from the one before it (nats);
        NaN before the first update.
    n_updates : keyframe updates so far (Algorithm 2 runs that resampled).
    iterations_since_update : tracking iterations since the target was last
        confirmed by a box (an accepted association); T_pts_missing of them
        deregister a target that is not converged.
    keyframe_T_w_c : (4, 4) camera pose of the last update (of creation before
        the first update).
    kld_streak : consecutive updates while converging with KLD below the threshold.
    created_t, last_update_t : log time (s) of creation and of the last update.
    states : [(t, state)] every state the target entered, from its creation.
    observations : :class:`ObservationLog` of (t, box, track_id), every accepted association; ``box`` is
        (xmin, ymin, xmax, ymax) in undistorted px.
    duplicate_of : id of the mapped target this one duplicates, if any.
    track_id : SORT id of the box that generated the target.
    n_points : number of points of the final cloud (kept when the points
        themselves are released, see :meth:`release_points`).
    """

    id: int
    state: TargetState
    points: FloatArray
    centre: FloatArray
    covariance: FloatArray
    entropy: float
    kld: float
    n_updates: int
    iterations_since_update: int
    keyframe_T_w_c: FloatArray
    kld_streak: int
    created_t: float
    last_update_t: float
    states: list[tuple[float, TargetState]] = field(default_factory=list)
    observations: ObservationLog = field(default_factory=ObservationLog)
    duplicate_of: int | None = None
    track_id: int = -1
    n_points: int = 0

    @classmethod
    def from_points(cls, target_id: int, points: FloatArray, t: float, T_w_c: FloatArray, track_id: int) -> Target:
        """A new tracking target from freshly generated points seen from camera pose ``T_w_c`` at log time ``t``."""
        centre, cov = gaussian_of(points)
        return cls(
            id=target_id, state=TargetState.TRACKING, points=points, centre=centre, covariance=cov,
            entropy=differential_entropy(cov), kld=math.nan, n_updates=0, iterations_since_update=0,
            keyframe_T_w_c=np.array(T_w_c, dtype=float), kld_streak=0, created_t=t, last_update_t=t,
            states=[(t, TargetState.TRACKING)], track_id=track_id, n_points=int(points.shape[0]))

    def set_points(self, points: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Replace the points and refresh centre, covariance and entropy; return the previous (centre, covariance)."""
        old = (self.centre, self.covariance)
        self.points = points
        self.n_points = int(points.shape[0])
        self.centre, self.covariance = gaussian_of(points)
        self.entropy = differential_entropy(self.covariance)
        return old

    def release_points(self) -> None:
        """Drop the (m, 3) points (about 48 KB at m = 2000), keeping every statistic and ``n_points``.

        For a deregistered target once its points are saved: the replay's
        memory must not grow with the number of targets a long log creates.
        """
        self.points = np.empty((0, 3))

    def enter(self, state: TargetState, t: float) -> TargetState:
        """Move to ``state`` at log time ``t``, recording it; return the previous state."""
        previous = self.state
        self.state = state
        self.states.append((t, state))
        return previous

    def to_record(self) -> dict[str, Any]:
        """The target as a plain, JSON-ready dict (the targets.json fields this stage knows).

        The RUN writer adds ``b_cylinder`` and ``points_file``. Non-finite
        numbers (the KLD before any update) become None.
        """
        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {
            "id": self.id,
            "state": self.state.value,
            "states": [{"t": t, "state": s.value} for t, s in self.states],
            "created_t": self.created_t,
            "last_update_t": self.last_update_t,
            "n_updates": self.n_updates,
            "n_points": self.n_points,
            "centre": [float(v) for v in self.centre],
            "covariance": [[float(v) for v in row] for row in self.covariance],
            "entropy": num(self.entropy),
            "kld": num(self.kld),
            "observations": [
                {"t": t, "box": [float(v) for v in box], "track_id": int(tid)} for t, box, tid in self.observations],
            "track_id": self.track_id,
            "duplicate_of": self.duplicate_of,
        }
