"""Coverage check of a mapping plan: how much of the b-cylinder the scanning band sees.

A planned view is a camera position ``p`` with yaw ``psi`` (the trajectory
sampled densely, camera at the UAV position as method.md assumes). A point
``q`` of the b-cylinder's side surface is inside the view's scanning band
when

- it faces the camera: the outward normal ``n(q)`` has ``n . (p - q) > 0``
  (the cylinder is convex, so this is also the self-occlusion test);
- its depression angle from ``p``, ``atan2(p_z - q_z, |p_xy - q_xy|)``, is
  within ``[delta - beta/2, delta + beta/2]``;
- its bearing from ``p`` is within half the horizontal field of view of
  ``psi``;
- it lies within ``max_range`` of ``p`` (mapping plans: the configured
  ``coverage_max_range``, 8 m like the reconstruction's depth limit, so that
  a distant glimpse during the approach does not count).

The side surface and its lowest 30 cm (where the base contact is) are
sampled on a regular grid (azimuth x height); coverage is the fraction of
grid points inside at least one view's band. By the heights rule the
mapping circles cover the side completely (docs/planning.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbrcli.planning.bcylinder import BCylinder

FloatArray = NDArray[np.float64]

ANGLE_TOL = 1e-6  # rad: a point exactly on a band edge counts as seen


@dataclass(frozen=True)
class Coverage:
    """Fractions in [0, 1] of the side surface (``side``) and of its lowest ``base_height`` m (``base``)."""

    side: float
    base: float
    base_height: float
    n_views: int

    def to_dict(self) -> dict[str, float | int]:
        """``{"side", "base", "base_height", "n_views"}`` for plan.json."""
        return {"side": self.side, "base": self.base, "base_height": self.base_height, "n_views": self.n_views}


def side_grid(cyl: BCylinder, z_lo: float, z_hi: float, n_azimuth: int, spacing: float) -> tuple[FloatArray, FloatArray]:
    """Points (P, 3) m on the side surface between heights z_lo and z_hi, and their outward normals (P, 3)."""
    n_z = max(2, int(math.ceil((z_hi - z_lo) / spacing)) + 1)
    az = 2.0 * math.pi * np.arange(n_azimuth) / n_azimuth
    zz = np.linspace(z_lo, z_hi, n_z)
    A, Z = np.meshgrid(az, zz, indexing="ij")
    normal = np.stack([np.cos(A), np.sin(A), np.zeros_like(A)], axis=-1).reshape(-1, 3)
    pts = np.stack([cyl.centre[0] + cyl.radius * np.cos(A), cyl.centre[1] + cyl.radius * np.sin(A), Z],
                   axis=-1).reshape(-1, 3)
    return pts, normal


def seen_by_views(points: FloatArray, normals: FloatArray, views: FloatArray, depression: float | FloatArray,
                  beta: float, hfov: float, max_range: float | None = None, chunk: int = 64) -> NDArray[np.bool_]:
    """Which of the (P, 3) points lie inside the scanning band of at least one of the (V, 4) views.

    ``depression`` (rad) is the camera's, one for all views or one a view
    (V,) (a gimbal that pitches during the pass). The angle tests are done on
    tangents and cosines (no arctangent): a
    depression ``phi`` is in ``[lo, hi]`` iff ``horiz tan(lo) <= dz <= horiz
    tan(hi)``, and a bearing is within ``h`` of the yaw iff the unit
    direction's dot product with the yaw's is at least ``cos(h)``. With
    ``max_range`` (m), a point farther than that from the camera is not seen.
    """
    seen = np.zeros(len(points), dtype=bool)
    # Depressions beyond +-90 deg do not exist: clamp the band so the tangent test stays valid.
    lim = math.pi / 2 - 1e-9
    dep = np.broadcast_to(np.asarray(depression, dtype=float), (len(views),))
    tan_lo_all = np.tan(np.maximum(dep - beta / 2.0 - ANGLE_TOL, -lim))
    tan_hi_all = np.tan(np.minimum(dep + beta / 2.0 + ANGLE_TOL, lim))
    cos_h = math.cos(min(hfov / 2.0 + ANGLE_TOL, math.pi))
    for start in range(0, len(views), chunk):
        v = views[start:start + chunk]
        tan_lo, tan_hi = tan_lo_all[None, start:start + chunk], tan_hi_all[None, start:start + chunk]
        dx = v[None, :, 0] - points[:, None, 0]  # (P, V) from point to camera
        dy = v[None, :, 1] - points[:, None, 1]
        dz = v[None, :, 2] - points[:, None, 2]
        facing = normals[:, None, 0] * dx + normals[:, None, 1] * dy > 0
        horiz = np.hypot(dx, dy)
        band = (dz >= horiz * tan_lo) & (dz <= horiz * tan_hi)
        ahead = -(dx * np.cos(v[None, :, 3]) + dy * np.sin(v[None, :, 3])) >= cos_h * horiz
        ok = facing & band & ahead
        if max_range is not None:
            ok &= dx * dx + dy * dy + dz * dz <= max_range * max_range
        seen |= np.any(ok, axis=1)
    return seen


def coverage(cyl: BCylinder, views: ArrayLike, depression: float | FloatArray, beta: float, hfov: float,
             base_height: float = 0.3, n_azimuth: int = 72, spacing: float = 0.1,
             max_range: float | None = None) -> Coverage:
    """Side and base coverage of ``cyl`` by (V, 4) views x, y, z (m), yaw (rad); angles in rad.

    ``depression`` is the camera's, for all views or (V,) one a view.

    The grid has ``n_azimuth`` azimuths and heights every ``spacing`` m;
    ``max_range`` (m) limits how far a view sees (the depth a reconstruction
    integrates), None for no limit.
    """
    v = np.asarray(views, dtype=float).reshape(-1, 4)
    pts, nrm = side_grid(cyl, cyl.z_min, cyl.z_max, n_azimuth, spacing)
    side = seen_by_views(pts, nrm, v, depression, beta, hfov, max_range)
    top = min(cyl.z_min + base_height, cyl.z_max)
    bpts, bnrm = side_grid(cyl, cyl.z_min, top, n_azimuth, spacing / 4.0)
    base = seen_by_views(bpts, bnrm, v, depression, beta, hfov, max_range)
    return Coverage(float(side.mean()), float(base.mean()), float(base_height), int(len(v)))
