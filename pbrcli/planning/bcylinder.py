"""The b-cylinder: the vertical cylinder that bounds a target's 3D points.

The method (method.md, "Motion") bounds a converging target by the
intersection of two vertical cylinders on the vertical axis through the
points' centre ``C_e`` (their mean):

- H1, the smallest such cylinder that holds every point: radius the largest
  horizontal distance of a point from the axis, heights the lowest and the
  highest point;
- H2, centred at ``C_e``: height six standard deviations of z
  (``C_e.z +- 3 sigma_z``), radius ``max(3 sigma_x, 3 sigma_y)``.

Both share the axis, so the intersection is again a vertical cylinder:
``radius = min(r1, r2)``, ``z_min = max(z1_min, C_e.z - 3 sigma_z)``,
``z_max = min(z1_max, C_e.z + 3 sigma_z)``. H2 trims the outliers that a
particle cloud always has; H1 trims H2 where the cloud is compact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbrcli.planning.errors import PlanError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class BCylinder:
    """A vertical cylinder ``{(x, y, z): |(x, y) - centre| <= radius, z_min <= z <= z_max}``.

    ``centre`` is the axis position (x, y) in metres (world, local ENU);
    ``z_min``, ``z_max`` and ``radius`` are metres. Construction refuses a
    non-finite, zero or negative size with :class:`PlanError`.
    """

    centre: tuple[float, float]
    z_min: float
    z_max: float
    radius: float

    def __post_init__(self) -> None:
        values = (*self.centre, self.z_min, self.z_max, self.radius)
        if len(self.centre) != 2 or not all(math.isfinite(v) for v in values):
            raise PlanError(f"b-cylinder must have a finite (x, y) centre and finite sizes, got {values}")
        if self.radius <= 0.0:
            raise PlanError(f"b-cylinder radius must be positive, got {self.radius}")
        if self.z_max <= self.z_min:
            raise PlanError(f"b-cylinder height must be positive, got z_min {self.z_min} >= z_max {self.z_max}")

    @property
    def height(self) -> float:
        """``z_max - z_min`` (m)."""
        return self.z_max - self.z_min

    @property
    def axis_xy(self) -> FloatArray:
        """The axis position (2,) m."""
        return np.array(self.centre, dtype=float)

    @property
    def top_centre(self) -> FloatArray:
        """Centre of the top face (3,) m."""
        return np.array([self.centre[0], self.centre[1], self.z_max])

    @property
    def centre_3d(self) -> FloatArray:
        """Centre of the cylinder (3,) m."""
        return np.array([self.centre[0], self.centre[1], 0.5 * (self.z_min + self.z_max)])

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Which of the (N, 3) points lie inside (boundary included)."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        r = np.hypot(p[:, 0] - self.centre[0], p[:, 1] - self.centre[1])
        out: NDArray[np.bool_] = (r <= self.radius) & (p[:, 2] >= self.z_min) & (p[:, 2] <= self.z_max)
        return out

    def to_dict(self) -> dict[str, Any]:
        """``{"centre": [x, y], "z_min", "z_max", "radius"}`` as in targets.json."""
        return {"centre": [float(self.centre[0]), float(self.centre[1])], "z_min": float(self.z_min),
                "z_max": float(self.z_max), "radius": float(self.radius)}

    @classmethod
    def from_dict(cls, data: object) -> BCylinder:
        """Inverse of :meth:`to_dict`; :class:`PlanError` on missing or non-numeric fields."""
        if not isinstance(data, dict):
            raise PlanError("b_cylinder must be an object with centre, z_min, z_max, radius")
        missing = [k for k in ("centre", "z_min", "z_max", "radius") if k not in data]
        if missing:
            raise PlanError(f"b_cylinder lacks {', '.join(missing)}")
        try:
            c = [float(v) for v in data["centre"]]
            if len(c) == 3:  # tolerate a 3D centre: its z is implied by z_min/z_max
                c = c[:2]
            if len(c) != 2:
                raise ValueError
            return cls((c[0], c[1]), float(data["z_min"]), float(data["z_max"]), float(data["radius"]))
        except (TypeError, ValueError):
            raise PlanError("b_cylinder fields must be numbers (centre [x, y])") from None


def fit_b_cylinder(points: ArrayLike) -> BCylinder:
    """Fit the b-cylinder H1 ∩ H2 to a target's (N, 3) points (m); see the module docstring.

    Raises :class:`PlanError` when there are fewer than 2 finite points or
    the cloud is degenerate (zero radius or height).

    Examples
    --------
    Points on a 2 m x 2 m x 1 m box: H1 has radius sqrt(2), H2's radius is
    3 std(x) = 3 m, so the b-cylinder takes H1's radius and H1's heights.
    """
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise PlanError(f"points must be an (N, 3) array, got shape {p.shape}")
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) < 2:
        raise PlanError(f"need at least 2 finite points to fit a b-cylinder, got {len(p)}")
    c = p.mean(axis=0)
    std = p.std(axis=0)
    r1 = float(np.max(np.hypot(p[:, 0] - c[0], p[:, 1] - c[1])))
    r2 = 3.0 * float(max(std[0], std[1]))
    z_min = max(float(p[:, 2].min()), float(c[2] - 3.0 * std[2]))
    z_max = min(float(p[:, 2].max()), float(c[2] + 3.0 * std[2]))
    return BCylinder((float(c[0]), float(c[1])), z_min, z_max, min(r1, r2))
