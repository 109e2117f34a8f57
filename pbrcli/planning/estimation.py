"""The b-cylinder estimation path: a circle in the search plane around a converging target.

The UAV circles the vertical line through the target's points' centre
``C_e`` at its search altitude ``z_uav``, at the radius that puts ``C_e``
``gamma_0`` below the horizon as seen from the circle:
``radius = (z_uav - C_e.z) / tan(gamma_0)`` (method.md). It starts at the
circle point nearest the UAV (the one on the UAV's azimuth from the axis),
flies counter-clockwise (seen from above) for ``turns`` turns and always
yaws towards the axis: ``yaw = azimuth + pi``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbrcli.planning.errors import PlanError

FloatArray = NDArray[np.float64]


def estimation_radius(centre_z: float, uav_z: float, gamma0: float) -> float:
    """``(uav_z - centre_z) / tan(gamma0)`` (m); :class:`PlanError` when the UAV is not above the centre."""
    if not 0.0 < gamma0 < math.pi / 2:
        raise PlanError(f"estimation angle gamma0 must be in (0, 90) degrees, got {math.degrees(gamma0)}")
    dz = uav_z - centre_z
    if not dz > 0:
        raise PlanError(f"the UAV (z = {uav_z:.2f} m) must be above the target centre (z = {centre_z:.2f} m) "
                        "to plan an estimation circle")
    return dz / math.tan(gamma0)


def estimation_circle(centre: ArrayLike, uav_position: ArrayLike, gamma0: float, n_keypoints: int,
                      turns: float) -> FloatArray:
    """Key points (n_keypoints, 4) x, y, z (m), yaw (rad, unwrapped) of the estimation circle.

    ``centre`` is ``C_e`` (3,) m, ``uav_position`` (3,) m the UAV when
    estimation starts (its z is the circle's altitude), ``gamma0`` rad.
    Key point ``j`` lies at azimuth ``theta_0 + 2 pi turns j / (n - 1)``
    from the axis, where ``theta_0`` is the UAV's azimuth (0 when the UAV is
    on the axis), so the first and last key points span the full ``turns``.
    """
    c = np.asarray(centre, dtype=float).reshape(3)
    u = np.asarray(uav_position, dtype=float).reshape(3)
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(u))):
        raise PlanError("estimation circle: the centre and the UAV position must be finite")
    if n_keypoints < 2 or turns <= 0:
        raise PlanError(f"estimation circle needs >= 2 key points and turns > 0, got {n_keypoints}, {turns}")
    radius = estimation_radius(float(c[2]), float(u[2]), gamma0)
    d = u[:2] - c[:2]
    theta0 = math.atan2(d[1], d[0]) if np.hypot(*d) > 1e-9 else 0.0
    theta = theta0 + 2.0 * math.pi * turns * np.arange(n_keypoints) / (n_keypoints - 1)
    x = c[0] + radius * np.cos(theta)
    y = c[1] + radius * np.sin(theta)
    return np.column_stack([x, y, np.full(n_keypoints, u[2]), theta + math.pi])


def yaw_towards(position: ArrayLike, axis_xy: ArrayLike) -> float:
    """Yaw (rad, ENU) that points the vehicle at ``position`` towards the vertical axis at ``axis_xy``."""
    p = np.asarray(position, dtype=float)
    a = np.asarray(axis_xy, dtype=float)
    return float(math.atan2(a[1] - p[1], a[0] - p[0]))
