"""Batched constant-velocity Kalman filter of SORT's box state, for many tracks at once.

Each track's state is ``x = [u, v, s, r, du, dv, ds]``: the box centre ``(u, v)``
in pixels, its area ``s`` in px^2, its aspect ratio ``r = w / h``, and the
velocities of the first three per frame. The measurement is ``z = [u, v, s, r]``.
The transition is constant velocity with a unit time step (one frame),

    u' = u + du,  v' = v + dv,  s' = s + ds,  r' = r,  velocities unchanged,

and the noise matrices are SORT's (all diagonal)::

    R  = diag(1, 1, 10, 10)                              measurement noise
    P0 = 10 * diag(1, 1, 1, 1, 1000, 1000, 1000)         initial covariance
    Q  = diag(1, 1, 1, 1, 0.01, 0.01, 0.0001)            process noise

Because F couples each position only with its own velocity, H picks positions
and R, P0, Q are diagonal, the covariance stays block diagonal for ever: an
independent 2x2 (position, velocity) block for each of u, v and s, and a
scalar for r. Giving r a velocity ``dr`` that starts at 0 with zero variance
and zero process noise turns r into a fourth block of the same form whose
velocity stays exactly 0, so all four channels share one code path. The
filter therefore keeps, per track, twenty numbers:

    rows  0-3   x_p = u, v, s, r          rows  4-7   x_v = du, dv, ds, dr (= 0)
    rows  8-11  Ppp (position variances)  rows 12-15  Ppv (covariances)
    rows 16-19  Pvv (velocity variances)

and predict/update are a few elementwise array operations over all tracks.
This is exactly the full-matrix linear Kalman filter (the zero blocks stay
exactly zero), up to floating-point rounding order. Tracks are stored
*field-major*, as a (20, N) table whose row ``k`` is field ``k`` of every
track, so that each field is a contiguous vector.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Rows of the field-major track table.
POS = slice(0, 4)  # u, v, s, r
VEL = slice(4, 8)  # du, dv, ds, dr
GAIN = slice(8, 16)  # Ppp and Ppv: divided by S they are the Kalman gains
PPP = slice(8, 12)
PPV = slice(12, 16)
PVV = slice(16, 20)
AREA_ROW, AREA_VEL_ROW = 2, 6
N_ROWS = 20

_Q_POS = np.array([[1.0], [1.0], [1.0], [1.0]])
_Q_VEL = np.array([[0.01], [0.01], [0.0001], [0.0]])
_R = np.array([[1.0], [1.0], [10.0], [10.0]])
_P0 = np.array([0.0] * 8 + [10.0] * 4 + [0.0] * 4 + [10000.0] * 3 + [0.0])


def boxes_to_measurements(boxes: FloatArray) -> FloatArray:
    """Corner boxes to SORT measurements, field-major.

    Parameters
    ----------
    boxes : (N, 4) float64
        ``xmin, ymin, xmax, ymax`` in pixels.

    Returns
    -------
    (4, N) float64
        Rows ``u = (xmin + xmax) / 2``, ``v = (ymin + ymax) / 2``, ``s = w h``
        (px^2) and ``r = w / h``, with ``w = xmax - xmin``, ``h = ymax - ymin``.
    """
    b = boxes.T
    z = np.empty((4, boxes.shape[0]))
    wh = b[2:4] - b[0:2]
    np.multiply(wh, 0.5, out=z[0:2])
    z[0:2] += b[0:2]
    np.multiply(wh[0], wh[1], out=z[2])
    np.divide(wh[0], wh[1], out=z[3])
    return z


def states_to_boxes(table: FloatArray) -> FloatArray:
    """Track states to corner boxes, field-major.

    ``w = sqrt(s r)`` and ``h = s / w``; the box is ``(u -+ w/2, v -+ h/2)``.
    A negative ``s r`` gives NaN (SORT removes such tracks). Call under
    ``np.errstate(invalid="ignore", divide="ignore")`` if that may happen.

    Parameters
    ----------
    table : (>=4, N) float64
        Rows ``u, v, s, r`` first.

    Returns
    -------
    (4, N) float64
        Rows ``xmin, ymin, xmax, ymax`` in pixels.
    """
    half = np.empty((2, table.shape[1]))
    np.multiply(table[2], table[3], out=half[0])
    np.sqrt(half[0], out=half[0])
    np.divide(table[2], half[0], out=half[1])
    half *= 0.5
    out = np.empty((4, table.shape[1]))
    np.subtract(table[0:2], half, out=out[0:2])
    np.add(table[0:2], half, out=out[2:4])
    return out


def initial_table(z: FloatArray, extra_rows: int = 0) -> FloatArray:
    """Fresh tracks for measurements ``z`` (4, N): state ``[z, 0, 0, 0, 0]``, covariance P0.

    Returns a (20 + extra_rows, N) table; the extra rows (the caller's
    bookkeeping) are zero.
    """
    table = np.zeros((N_ROWS + extra_rows, z.shape[1]))
    table[:N_ROWS] = _P0[:, None]
    table[0:4] = z
    return table


def predict(table: FloatArray) -> None:
    """Predict every track one frame ahead, in place.

    First SORT's area guard: where ``s + ds <= 0`` the area velocity ``ds`` is
    set to 0, so that the predicted area stays positive. Then
    ``x <- F x`` and ``P <- F P F^T + Q``, which per channel block is

        x_p <- x_p + x_v,
        Ppp <- Ppp + 2 Ppv + Pvv + q_p,   Ppv <- Ppv + Pvv,   Pvv <- Pvv + q_v.

    Parameters
    ----------
    table : (20, N) float64
        Field-major track table, modified in place.
    """
    area_vel = table[AREA_VEL_ROW]
    area_vel[table[AREA_ROW] + area_vel <= 0.0] = 0.0
    table[POS] += table[VEL]
    pvv = table[PVV]
    ppv = table[PPV]
    table[PPP] += 2.0 * ppv + pvv + _Q_POS
    ppv += pvv
    pvv += _Q_VEL


def update(table: FloatArray, z: FloatArray) -> FloatArray:
    """Kalman update of tracks with their measurements; returns the updated table.

    Per channel block, with innovation ``y = z - x_p`` and ``S = Ppp + r_m``:
    gains ``K_p = Ppp / S``, ``K_v = Ppv / S``; ``x_p += K_p y``,
    ``x_v += K_v y``; ``Pvv -= K_v Ppv``, then ``Ppv *= 1 - K_p`` and
    ``Ppp *= 1 - K_p``. This is ``K = P H^T (H P H^T + R)^-1``,
    ``x += K (z - H x)``, ``P = (I - K H) P`` written out for SORT's block
    structure (for r, ``Ppv = 0`` so its velocity stays 0).

    Parameters
    ----------
    table : (20, K) float64
        The matched tracks (a copy; it is modified and returned).
    z : (4, K) float64
        Their measurements ``u, v, s, r``.
    """
    k = table.shape[1]
    s = table[PPP] + _R
    gain = table[GAIN].reshape(2, 4, k) / s  # [K_p; K_v]
    y = z - table[POS]
    table[0:8] += (gain * y).reshape(8, k)
    kv = gain[1]
    table[PVV] -= kv * table[PPV]
    one_minus_kp = 1.0 - gain[0]
    table[PPP] *= one_minus_kp
    table[PPV] *= one_minus_kp
    return table
