"""Minimum-snap trajectories through key points (after Richter, Bry and Roy).

Each of x, y, z and yaw is a piecewise polynomial of degree ``n >= 9``; piece
``i`` runs for ``T_i`` seconds and is written in its normalised time
``s = (t - t_i) / T_i`` in [0, 1]: ``p_i(s) = sum_k a_ik s^k``, so that
``d^r p / dt^r = T_i^-r d^r p / ds^r``. The coefficients minimise the snap
cost ``sum_i int_0^T_i (d^4 p_i / dt^4)^2 dt = sum_i T_i^-7 a_i^T Q a_i``
with ``Q_kl = k!/(k-4)! l!/(l-4)! / (k + l - 7)`` (k, l >= 4), subject to

- ``p_i(0) = w_i`` and ``p_i(1) = w_{i+1}`` (through every key point),
- derivatives 1 to 4 (velocity to snap) continuous at every joint,
- derivatives 1 to 4 zero at both ends (start and stop at rest).

That is an equality-constrained quadratic programme; its KKT system
``[[2 Q, A^T], [A, 0]] [a; lambda] = [0; b]`` is sparse and banded and is
solved once, for the four axes together, with a sparse LU factorisation.

Segment times come from a trapezoidal speed profile over the path's arc
length (speed ``v_max``, acceleration ``a_max``, and the yaw change at the yaw
rate limit), are balanced by a few re-solves (see :func:`min_snap_trajectory`),
then all times are scaled by one factor ``k``: that keeps the
optimal shape (the cost and every constraint scale uniformly) while velocity
scales by ``1/k``, acceleration by ``1/k^2`` and yaw rate by ``1/k``. ``k`` is
set from the peaks of a dense sampling (64 samples a piece) and checked
again on a denser one (256 a piece) until speed, acceleration and yaw rate
are all within their limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.linalg import splu

from pbrcli.planning.errors import PlanError

FloatArray = NDArray[np.float64]

SNAP = 4  # the derivative whose square is minimised
CHECK_SAMPLES = 256  # samples a piece in the final limit check
LIMIT_MARGIN = 0.999  # sampled peaks are scaled to this fraction of the limits


def _falling(k: NDArray[np.int64], r: int) -> FloatArray:
    """k! / (k - r)! elementwise (0 where k < r)."""
    out = np.ones(k.shape, dtype=float)
    for j in range(r):
        out *= k - j
    return np.where(k >= r, out, 0.0)


@dataclass(frozen=True)
class Trajectory:
    """A piecewise-polynomial trajectory of x, y, z (m) and yaw (rad, unwrapped), time from 0 (s).

    ``breaks`` (N+1,) are the piece start times, ``coeffs`` (N, n+1, 4) the
    coefficients of each piece in its normalised time (see the module
    docstring). ``keypoints`` (N+1, 4) are the points it passes through at
    ``breaks``; ``v_max``, ``a_max``, ``yaw_rate_max`` the limits it was
    scaled to, and ``max_speed``, ``max_acceleration``, ``max_yaw_rate`` the
    peaks measured on a dense sampling (256 samples a piece).
    """

    breaks: FloatArray
    coeffs: FloatArray
    keypoints: FloatArray
    v_max: float
    a_max: float
    yaw_rate_max: float
    max_speed: float = 0.0
    max_acceleration: float = 0.0
    max_yaw_rate: float = 0.0

    @property
    def duration(self) -> float:
        """Total time (s)."""
        return float(self.breaks[-1] - self.breaks[0])

    @property
    def degree(self) -> int:
        """Polynomial degree of the pieces."""
        return int(self.coeffs.shape[1] - 1)

    def derivative(self, t: ArrayLike, order: int = 0) -> FloatArray:
        """The ``order``-th time derivative of (x, y, z, yaw) at times ``t`` (T,) s: (T, 4).

        Times are clamped to [0, duration]: before the start and after the
        end the vehicle holds its end points (at rest).
        """
        tt = np.clip(np.asarray(t, dtype=float).reshape(-1), self.breaks[0], self.breaks[-1])
        i = np.clip(np.searchsorted(self.breaks, tt, side="right") - 1, 0, len(self.breaks) - 2)
        T = np.diff(self.breaks)[i]
        s = (tt - self.breaks[i]) / T
        c = self.coeffs[i]
        # Horner's rule on the differentiated coefficients k!/(k-r)! a_k.
        k = np.arange(self.coeffs.shape[1])
        fac = _falling(k, order)
        out = np.zeros((len(tt), self.coeffs.shape[2]))
        for j in range(self.coeffs.shape[1] - 1, order - 1, -1):
            out = out * s[:, None] + fac[j] * c[:, j, :]
        result: FloatArray = out / (T**order)[:, None]
        return result

    def grid_derivative(self, per_piece: int, order: int) -> FloatArray:
        """The ``order``-th derivative at ``per_piece`` evenly spaced times in every piece: (N, per_piece, 4).

        Every piece shares the same normalised times, so this is one matrix
        product, the fast path of the limit checks.
        """
        s = np.arange(per_piece) / per_piece
        k = np.arange(self.coeffs.shape[1])
        powers = np.where(k >= order, s[:, None] ** np.maximum(k - order, 0), 0.0) * _falling(k, order)
        T = np.diff(self.breaks)
        out: FloatArray = np.einsum("sk,nkd->nsd", powers, self.coeffs) / (T**order)[:, None, None]
        return out

    def sample(self, t: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Position (T, 3) m, velocity (T, 3) m/s, acceleration (T, 3) m/s^2 and yaw (T,) rad at ``t`` (s)."""
        p = self.derivative(t, 0)
        v = self.derivative(t, 1)
        a = self.derivative(t, 2)
        return p[:, :3], v[:, :3], a[:, :3], p[:, 3]

    def dense_times(self, per_piece: int = CHECK_SAMPLES) -> FloatArray:
        """``per_piece`` evenly spaced times in every piece, plus the end (s)."""
        s = np.arange(per_piece) / per_piece
        T = np.diff(self.breaks)
        t = (self.breaks[:-1, None] + T[:, None] * s[None, :]).reshape(-1)
        return np.append(t, self.breaks[-1])

    def peaks(self, per_piece: int = CHECK_SAMPLES) -> tuple[float, float, float]:
        """Peak speed (m/s), acceleration norm (m/s^2) and |yaw rate| (rad/s) on a dense sampling."""
        v = self.grid_derivative(per_piece, 1)
        a = self.grid_derivative(per_piece, 2)
        # The end point is at rest by construction: the grid's half-open pieces miss nothing.
        return (float(np.sqrt(np.max(np.sum(v[..., :3] ** 2, axis=-1)))),
                float(np.sqrt(np.max(np.sum(a[..., :3] ** 2, axis=-1)))), float(np.max(np.abs(v[..., 3]))))

    def path(self, spacing: float = 0.1) -> FloatArray:
        """Positions (M, 3) m sampled about every ``spacing`` m of arc length (for follow checks)."""
        t = self.dense_times(32)
        p = self.derivative(t, 0)[:, :3]
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        if arc[-1] <= 0:
            return p[:1]
        n = max(2, int(math.ceil(arc[-1] / spacing)) + 1)
        target = np.linspace(0.0, arc[-1], n)
        return np.column_stack([np.interp(target, arc, p[:, d]) for d in range(3)])


def _clean_keypoints(keypoints: ArrayLike) -> FloatArray:
    kp = np.asarray(keypoints, dtype=float)
    if kp.ndim != 2 or kp.shape[1] not in (3, 4):
        raise PlanError(f"key points must be (N, 4) x, y, z, yaw (or (N, 3)), got shape {kp.shape}")
    if kp.shape[1] == 3:
        kp = np.column_stack([kp, np.zeros(len(kp))])
    if not np.all(np.isfinite(kp)):
        raise PlanError("key points must be finite")
    kp = kp.copy()
    kp[:, 3] = np.unwrap(kp[:, 3])
    # Coincident consecutive key points would make a zero-time piece.
    keep = np.ones(len(kp), dtype=bool)
    step = np.linalg.norm(np.diff(kp[:, :3], axis=0), axis=1)
    dyaw = np.abs(np.diff(kp[:, 3]))
    keep[1:] = (step > 1e-6) | (dyaw > 1e-6)
    kp = kp[keep]
    if len(kp) < 2:
        raise PlanError("a trajectory needs at least 2 distinct key points")
    return kp


def allocate_times(keypoints: FloatArray, v_max: float, a_max: float, yaw_rate_max: float) -> FloatArray:
    """Initial piece durations (N,) s from a trapezoidal speed profile along the polyline.

    The vehicle accelerates at ``a_max`` to ``v_max`` from the first key
    point and decelerates to rest at the last; a key point is reached when the
    profile's distance reaches its arc length. A piece is never shorter than
    its yaw change at ``yaw_rate_max``, nor than 10 ms.
    """
    d = np.linalg.norm(np.diff(keypoints[:, :3], axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(d)])
    total = arc[-1]
    # Trapezoid (or triangle when too short to reach v_max).
    d_acc = min(v_max**2 / (2 * a_max), total / 2)
    v_peak = math.sqrt(2 * a_max * d_acc)

    def time_at(x: FloatArray) -> FloatArray:
        up = np.sqrt(2 * np.minimum(x, d_acc) / a_max)
        cruise = np.clip(x - d_acc, 0, total - 2 * d_acc) / v_max
        down_dist = np.clip(x - (total - d_acc), 0, d_acc)
        # Time to cover down_dist while decelerating from v_peak.
        disc = np.maximum(v_peak**2 - 2 * a_max * down_dist, 0.0)
        down = (v_peak - np.sqrt(disc)) / a_max
        return np.asarray(np.where(x > 0, up, 0.0) + cruise + down)

    times = np.diff(time_at(arc))
    yaw_time = np.abs(np.diff(keypoints[:, 3])) / yaw_rate_max
    return np.asarray(np.maximum.reduce([times, yaw_time, np.full_like(times, 0.01)]))


def _solve_coefficients(keypoints: FloatArray, T: FloatArray, degree: int) -> FloatArray:
    """Minimum-snap coefficients (N, degree+1, 4) for fixed piece durations ``T`` (N,)."""
    n_seg = len(T)
    m = degree + 1
    k = np.arange(m)
    t_ref = float(np.median(T))
    tau = T / t_ref  # the optimum does not change when every time is scaled alike
    # Snap cost of one piece in normalised time.
    kk, ll = np.meshgrid(k, k, indexing="ij")
    denom = np.where((kk >= SNAP) & (ll >= SNAP), kk + ll - 2 * SNAP + 1, 1)
    q = np.outer(_falling(k, SNAP), _falling(k, SNAP)) / denom
    blocks = [2.0 * q * tau_i ** (1 - 2 * SNAP) for tau_i in tau]
    H = sp.block_diag(blocks, format="csr")

    at0 = np.stack([_falling(k, r) * (k == r) for r in range(SNAP + 1)])  # row r: d^r/ds^r at s = 0
    at1 = np.stack([_falling(k, r) for r in range(SNAP + 1)])  # at s = 1
    seg = np.arange(n_seg)
    blocks_r: list[FloatArray] = []  # each: (rows, m) coefficient rows
    blocks_c: list[NDArray[np.int64]] = []  # the segment each row applies to
    blocks_row: list[NDArray[np.int64]] = []
    rhs_parts: list[FloatArray] = []
    n_rows = 0

    def add(coef: FloatArray, segs: NDArray[np.int64], rows: NDArray[np.int64]) -> None:
        blocks_r.append(coef)
        blocks_c.append(segs)
        blocks_row.append(rows)

    # Through the key points: p_i(0) = w_i, p_i(1) = w_{i+1}.
    add(np.repeat(at0[:1], n_seg, axis=0), seg, 2 * seg)
    add(np.repeat(at1[:1], n_seg, axis=0), seg, 2 * seg + 1)
    rhs_parts.append(np.stack([keypoints[:-1], keypoints[1:]], axis=1).reshape(-1, 4))
    n_rows = 2 * n_seg
    inner = np.arange(n_seg - 1)
    for r in range(1, SNAP + 1):
        # At rest at both ends.
        add(at0[r][None, :], np.array([0]), np.array([n_rows]))
        add(at1[r][None, :], np.array([n_seg - 1]), np.array([n_rows + 1]))
        n_rows += 2
        if n_seg > 1:
            # tau^-r scaling keeps the time derivative (not the s derivative) continuous.
            rows_r = n_rows + inner
            add(at1[r][None, :] * (tau[:-1] ** -r)[:, None], inner, rows_r)
            add(-at0[r][None, :] * (tau[1:] ** -r)[:, None], inner + 1, rows_r)
            n_rows += n_seg - 1
    rhs = np.zeros((n_rows, 4))
    rhs[: 2 * n_seg] = rhs_parts[0]
    coef = np.concatenate(blocks_r)
    segs = np.concatenate(blocks_c)
    rows_all = np.concatenate(blocks_row)
    rr = np.repeat(rows_all, m)
    cc = (segs[:, None] * m + k[None, :]).reshape(-1)
    vv = coef.reshape(-1)
    nz = vv != 0
    A = sp.csr_matrix((vv[nz], (rr[nz], cc[nz])), shape=(n_rows, n_seg * m))
    kkt = sp.bmat([[H, A.T], [A, None]], format="csc")
    b = np.concatenate([np.zeros((n_seg * m, 4)), rhs])
    try:
        sol = splu(kkt).solve(b)
    except RuntimeError as exc:  # a singular system: degenerate key points
        raise PlanError(f"the minimum-snap system is singular ({exc})") from None
    coeffs = sol[: n_seg * m].reshape(n_seg, m, 4)
    if not np.all(np.isfinite(coeffs)):
        raise PlanError("the minimum-snap solution is not finite (degenerate key points)")
    return np.asarray(coeffs)


def _piece_ratios(traj: Trajectory, per_piece: int = 32) -> FloatArray:
    """Per piece, how hard it pushes its hardest limit: max(v / v_max, sqrt(a / a_max), yaw rate / limit)."""
    v = traj.grid_derivative(per_piece, 1)
    a = traj.grid_derivative(per_piece, 2)
    rv = np.sqrt(np.sum(v[..., :3] ** 2, axis=-1)).max(axis=1) / traj.v_max
    ra = np.sqrt(np.sqrt(np.sum(a[..., :3] ** 2, axis=-1)).max(axis=1) / traj.a_max)
    rw = np.abs(v[..., 3]).max(axis=1) / traj.yaw_rate_max
    return np.asarray(np.maximum.reduce([rv, ra, rw]))


def min_snap_trajectory(keypoints: ArrayLike, v_max: float, a_max: float, degree: int = 9,
                        yaw_rate_max: float = math.radians(45.0), refine: int = 4) -> Trajectory:
    """The minimum-snap trajectory through (N, 4) key points x, y, z (m), yaw (rad), within limits.

    Starts and ends at rest; passes every key point (yaw unwrapped first);
    speed <= ``v_max`` (m/s), acceleration norm <= ``a_max`` (m/s^2) and
    |yaw rate| <= ``yaw_rate_max`` (rad/s) on a 256-samples-a-piece check.
    (N, 3) key points get yaw 0. Raises :class:`PlanError` on limits <= 0,
    a degree below 9, or fewer than 2 distinct key points.

    ``refine`` rounds of time balancing come before the uniform scaling:
    each piece's duration is multiplied by ``sqrt(rho_i / median(rho))``
    (clipped to [0.7, 1.4]), ``rho_i`` how hard the piece pushes its hardest
    limit, and the snap problem solved again (stopping early once a round
    gains less than 0.5 %); the allocation with the shortest flight once
    scaled is kept. This evens the speed along the path (the start and end
    pieces, which must accelerate from rest, get more time), so that the
    uniform scaling leaves a shorter flight: 153 s -> 98 s for a 13.5 m
    estimation circle at 1 m/s.
    """
    for name, value in (("v_max", v_max), ("a_max", a_max), ("yaw_rate_max", yaw_rate_max)):
        if not (value > 0 and math.isfinite(value)):
            raise PlanError(f"trajectory limit {name} must be positive, got {value}")
    if degree < 2 * SNAP + 1:
        raise PlanError(f"minimum-snap pieces need degree >= 9, got {degree}")
    kp = _clean_keypoints(keypoints)
    T = allocate_times(kp, v_max, a_max, yaw_rate_max)
    best: tuple[float, FloatArray, FloatArray] | None = None
    # One piece has nothing to balance against.
    rounds = refine if len(T) > 1 else 0
    for it in range(rounds + 1):
        coeffs = _solve_coefficients(kp, T, degree)
        ratio = _piece_ratios(Trajectory(np.concatenate([[0.0], np.cumsum(T)]), coeffs, kp, v_max, a_max,
                                         yaw_rate_max))
        # The flight time once uniformly scaled to the limits: keep the shortest allocation seen.
        flight = float(np.sum(T) * np.max(ratio))
        gain = 1.0 if best is None else 1.0 - flight / best[0]
        if best is None or flight < best[0]:
            best = (flight, T, coeffs)
        ok = ratio > 0
        if it == rounds or not np.any(ok) or gain < 0.005:
            break
        # Pieces that push a limit harder than the others get more time, the others less (damped).
        factor = np.clip(np.sqrt(np.where(ok, ratio, 1.0) / np.median(ratio[ok])), 0.7, 1.4)
        T = np.where(ok, T * factor, T)
    assert best is not None
    _, T, coeffs = best
    breaks = np.concatenate([[0.0], np.cumsum(T)])
    traj = Trajectory(breaks, coeffs, kp, v_max, a_max, yaw_rate_max)
    scale = 1.0
    for per_piece in (64, CHECK_SAMPLES, CHECK_SAMPLES, CHECK_SAMPLES):
        v, a, w = traj.peaks(per_piece)
        # One factor k: v and yaw rate scale by 1/k, acceleration by 1/k^2. The margin covers
        # peaks that fall between samples.
        k = max(v / v_max, math.sqrt(a / a_max), w / yaw_rate_max) / LIMIT_MARGIN
        if per_piece == CHECK_SAMPLES and k <= 1.0:
            break
        scale *= k
        traj = Trajectory(np.concatenate([[0.0], np.cumsum(T * scale)]), coeffs, kp, v_max, a_max, yaw_rate_max)
    v, a, w = traj.peaks(CHECK_SAMPLES)
    return Trajectory(traj.breaks, coeffs, kp, v_max, a_max, yaw_rate_max, v, a, w)


def concatenate(trajectories: list[Trajectory]) -> Trajectory:
    """Fly rest-to-rest trajectories one after the other, as one :class:`Trajectory`.

    Each piece ends at rest (derivatives 1 to 4 zero) and the next starts at
    rest at the same point, so the joined trajectory is still continuous up
    to snap. Yaw of a later trajectory is shifted by whole turns to start
    where the previous one ended. Limits and peaks are the strictest / largest.
    """
    if not trajectories:
        raise PlanError("nothing to concatenate")
    breaks = [trajectories[0].breaks]
    coeffs = [trajectories[0].coeffs]
    kps = [trajectories[0].keypoints]
    for tr in trajectories[1:]:
        c = tr.coeffs.copy()
        shift = 2 * math.pi * round((kps[-1][-1, 3] - tr.keypoints[0, 3]) / (2 * math.pi))
        c[:, 0, 3] += shift  # the constant term carries the yaw offset
        breaks.append(tr.breaks[1:] + breaks[-1][-1])
        coeffs.append(c)
        k = tr.keypoints.copy()
        k[:, 3] += shift
        kps.append(k[1:])
    first = trajectories[0]
    return Trajectory(np.concatenate(breaks), np.concatenate(coeffs), np.concatenate(kps),
                      min(t.v_max for t in trajectories), min(t.a_max for t in trajectories),
                      min(t.yaw_rate_max for t in trajectories), max(t.max_speed for t in trajectories),
                      max(t.max_acceleration for t in trajectories), max(t.max_yaw_rate for t in trajectories)
                      ) if len(trajectories) > 1 else first
