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
and R, P0, Q are diagonal, the covariance stays block diagonal for ever: three
independent 2x2 (position, velocity) blocks for u, v, s and a scalar for r. The
filter therefore keeps, per track, the ten numbers

    [Ppp_u, Ppp_v, Ppp_s,  Ppv_u, Ppv_v, Ppv_s,  Pvv_u, Pvv_v, Pvv_s,  P_r]

instead of a 7x7 matrix, and predict/update are a few elementwise array
operations over all tracks. This is exactly the full-matrix linear Kalman filter
(the zero blocks stay exactly zero), up to floating-point rounding order.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: Columns of a track row: 7 state entries then 10 covariance entries.
STATE = slice(0, 7)
POS = slice(0, 3)  # u, v, s: the entries that have a velocity
VEL = slice(4, 7)  # du, dv, ds
R_COL = 3  # aspect ratio r
PPP = slice(7, 10)
PPV = slice(10, 13)
PVV = slice(13, 16)
PR_COL = 16
ROW_WIDTH = 17

_Q_POS = np.array([1.0, 1.0, 1.0])
_Q_VEL = np.array([0.01, 0.01, 0.0001])
_Q_R = 1.0
_R_POS = np.array([1.0, 1.0, 10.0])
_R_R = 10.0
_P0 = np.array([0, 0, 0, 0, 0, 0, 0, 10, 10, 10, 0, 0, 0, 10000, 10000, 10000, 10], dtype=np.float64)


def boxes_to_measurements(boxes: FloatArray) -> FloatArray:
    """Corner boxes to SORT measurements.

    Parameters
    ----------
    boxes : (N, 4) float64
        ``xmin, ymin, xmax, ymax`` in pixels.

    Returns
    -------
    (N, 4) float64
        ``u = (xmin + xmax) / 2``, ``v = (ymin + ymax) / 2``, ``s = w h`` (px^2)
        and ``r = w / h`` with ``w = xmax - xmin``, ``h = ymax - ymin``.
    """
    w = boxes[:, 2] - boxes[:, 0]
    h = boxes[:, 3] - boxes[:, 1]
    z = np.empty((boxes.shape[0], 4))
    z[:, 0] = boxes[:, 0] + w / 2.0
    z[:, 1] = boxes[:, 1] + h / 2.0
    z[:, 2] = w * h
    z[:, 3] = w / h
    return z


def states_to_boxes(rows: FloatArray) -> FloatArray:
    """Track rows (or states) to corner boxes.

    ``w = sqrt(s r)`` and ``h = s / w``; the box is ``(u -+ w/2, v -+ h/2)``.
    A negative ``s r`` gives NaN (SORT removes such tracks).

    Parameters
    ----------
    rows : (N, >=4) float64
        The first four columns are ``u, v, s, r``.

    Returns
    -------
    (N, 4) float64
        ``xmin, ymin, xmax, ymax`` in pixels.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.sqrt(rows[:, 2] * rows[:, 3])
        h = rows[:, 2] / w
    out = np.empty((rows.shape[0], 4))
    hw = w / 2.0
    hh = h / 2.0
    out[:, 0] = rows[:, 0] - hw
    out[:, 1] = rows[:, 1] - hh
    out[:, 2] = rows[:, 0] + hw
    out[:, 3] = rows[:, 1] + hh
    return out


def initial_rows(z: FloatArray) -> FloatArray:
    """Fresh track rows for measurements ``z`` (N, 4): state ``[z, 0, 0, 0]``, covariance P0."""
    rows = np.tile(_P0, (z.shape[0], 1))
    rows[:, 0:4] = z
    return rows


def predict(rows: FloatArray) -> None:
    """Predict every track one frame ahead, in place.

    First SORT's area guard: where ``s + ds <= 0`` the area velocity ``ds`` is
    set to 0, so that the predicted area stays positive. Then
    ``x <- F x`` and ``P <- F P F^T + Q``, which per (position, velocity) block is

        Ppp <- Ppp + 2 Ppv + Pvv + q_p,   Ppv <- Ppv + Pvv,   Pvv <- Pvv + q_v,

    and ``P_r <- P_r + 1`` for the aspect ratio.

    Parameters
    ----------
    rows : (N, 17) float64
        Track rows (state then covariance entries), modified in place.
    """
    area_vel = rows[:, 6]
    area_vel[rows[:, 2] + area_vel <= 0.0] = 0.0
    rows[:, POS] += rows[:, VEL]
    pvv = rows[:, PVV]
    ppv = rows[:, PPV]
    rows[:, PPP] += 2.0 * ppv + pvv + _Q_POS
    ppv += pvv
    pvv += _Q_VEL
    rows[:, PR_COL] += _Q_R


def update(rows: FloatArray, z: FloatArray) -> FloatArray:
    """Kalman update of track rows with their measurements; returns the updated rows.

    Per (position, velocity) block with innovation ``y = z - x_p`` and
    ``S = Ppp + r_m``: gains ``K_p = Ppp / S``, ``K_v = Ppv / S``;
    ``x_p += K_p y``, ``x_v += K_v y``; ``Pvv -= K_v Ppv``,
    ``Ppv *= 1 - K_p``, ``Ppp *= 1 - K_p``. The aspect ratio is a scalar filter
    with ``r_m = 10``. This is ``K = P H^T (H P H^T + R)^-1``,
    ``x += K (z - H x)``, ``P = (I - K H) P`` written out for SORT's block
    structure.

    Parameters
    ----------
    rows : (K, 17) float64
        The matched tracks' rows (a copy; it is modified and returned).
    z : (K, 4) float64
        Their measurements ``u, v, s, r``.
    """
    ppp = rows[:, PPP]
    ppv = rows[:, PPV]
    s = ppp + _R_POS
    kp = ppp / s
    kv = ppv / s
    y = z[:, 0:3] - rows[:, POS]
    rows[:, POS] += kp * y
    rows[:, VEL] += kv * y
    rows[:, PVV] -= kv * ppv
    one_minus = 1.0 - kp
    ppv *= one_minus
    ppp *= one_minus
    pr = rows[:, PR_COL]
    kr = pr / (pr + _R_R)
    rows[:, R_COL] += kr * (z[:, 3] - rows[:, R_COL])
    rows[:, PR_COL] = pr * (1.0 - kr)
    return rows
