"""The minimum tipping angle of a rock resting on a contact (quasi-static toppling).

For a rigid rock of centre of mass ``c`` resting on a flat basal contact at
height ``z0``, seen from above the contact outline is the convex hull of the
contact points. Tipping about one edge of that hull needs the centre of mass
to rotate over it: the angle is

    alpha_e = atan(d_e / (c_z - z0))

where ``d_e`` is the horizontal distance from the plumb point of ``c`` to the
edge line. The rock's minimum tipping angle is the smallest ``alpha_e``; the
toppling acceleration is ``g * tan(alpha)``. Angles in radians, lengths in
metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError

FloatArray = NDArray[np.float64]

G = 9.80665  # m/s^2


@dataclass(frozen=True)
class TippingResult:
    """Minimum tipping angle ``alpha`` (rad) and the outward direction (rad, ENU, from +x) it tips to."""

    alpha: float
    direction: float
    outline: FloatArray  # (K, 2) convex contact outline, counter-clockwise
    edge_alphas: FloatArray  # (K,) alpha of each outline edge, edge i from outline[i] to outline[i+1]
    edge_directions: FloatArray  # (K,) outward normal direction of each edge
    plumb_inside: bool

    @property
    def toppling_acceleration(self) -> float:
        """Quasi-static toppling acceleration ``g tan(alpha)`` in m/s^2."""
        return float(G * np.tan(self.alpha))


def contact_outline(contact_xy: FloatArray) -> FloatArray:
    """Convex hull (counter-clockwise, (K, 2)) of contact points seen from above."""
    pts = np.asarray(contact_xy, dtype=float).reshape(-1, 2)
    if len(pts) < 3:
        raise ValueError("a contact outline needs at least three points")
    try:
        hull = ConvexHull(pts)
    except QhullError as exc:
        raise ValueError("the contact points are collinear: no contact area") from exc
    return np.asarray(pts[hull.vertices], dtype=float)  # qhull gives 2-D hulls counter-clockwise


def min_tipping_angle(contact_xy: FloatArray, centre_of_mass: FloatArray, contact_z: float) -> TippingResult:
    """Minimum tipping angle over the edges of the contact outline.

    ``contact_xy`` (N, 2) contact points (m), ``centre_of_mass`` (3,) m,
    ``contact_z`` the contact height (m). If the plumb point lies outside the
    outline the rock is not resting stably and alpha is 0 towards the nearest
    edge that it lies beyond.
    """
    outline = contact_outline(contact_xy)
    c = np.asarray(centre_of_mass, dtype=float)
    height = float(c[2] - contact_z)
    if height <= 0:
        raise ValueError("the centre of mass must lie above the contact")
    a = outline
    b = np.roll(outline, -1, axis=0)
    edge = b - a
    length = np.linalg.norm(edge, axis=1)
    # Outward normal of a counter-clockwise polygon edge (dx, dy) is (dy, -dx).
    normal = np.stack([edge[:, 1], -edge[:, 0]], axis=1) / length[:, None]
    # Signed distance of the plumb point inside each edge line (positive = inside).
    inside = np.einsum("ij,ij->i", a - c[:2], normal)
    alphas = np.arctan2(np.maximum(inside, 0.0), height)
    i = int(np.argmin(inside))
    directions = np.arctan2(normal[:, 1], normal[:, 0])
    return TippingResult(
        alpha=float(alphas[i]),
        direction=float(directions[i]),
        outline=outline,
        edge_alphas=alphas,
        edge_directions=directions,
        plumb_inside=bool(np.all(inside > 0)),
    )


def alpha_by_direction(result: TippingResult, centre_of_mass: FloatArray, contact_z: float,
                       n_directions: int = 72) -> tuple[FloatArray, FloatArray]:
    """Tipping angle as a function of the direction of the push (rad, ENU from +x).

    For a push towards direction theta, the rock pivots about the outline's
    support line in that direction: ``d(theta) = max over outline of
    (p - c) . u(theta)``, ``alpha(theta) = atan(d / height)``.
    """
    c = np.asarray(centre_of_mass, dtype=float)
    theta = np.linspace(-np.pi, np.pi, n_directions, endpoint=False)
    u = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    support = ((result.outline - c[:2]) @ u.T).max(axis=0)
    return theta, np.arctan2(np.maximum(support, 0.0), c[2] - contact_z)
