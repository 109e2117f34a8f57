"""The mapping path: horizontal circles around the b-cylinder, stacked by the scanning band.

Every circle is centred on the b-cylinder's axis with radius
``r_c = r_e + r_m`` (``r_e`` the b-cylinder radius, ``r_m`` the distance kept
from its surface). The camera looks at the axis, ``delta`` below the horizon
(the mapping depression angle); its scanning band is the vertical angle
``beta`` centred on ``delta``, from ``delta - beta/2`` (upper edge) to
``delta + beta/2`` (lower edge). From height ``z`` the band covers, on the
near side of the cylinder (horizontal distance ``r_m``), the heights
``[z - r_m tan(delta + beta/2), z - r_m tan(delta - beta/2)]``: a band of
height ``h = r_m (tan(delta + beta/2) - tan(delta - beta/2))``.

The heights rule (method.md):

- the first circle is where the lower edge just reaches the bottom:
  ``z_1 = z_min + r_m tan(delta + beta/2)``;
- each next circle is one band height higher: ``z_k = z_1 + (k - 1) h``;
- the last circle is the first one from which the upper edge sees the centre
  of the top face (at horizontal distance ``r_c``):
  ``z_K >= z_max + r_c tan(delta - beta/2)``.

Worked example (docs/planning.md): ``delta = 45, beta = 40`` deg, ``r_m = 1.5``
m, a b-cylinder of radius 1 m from z = 0 to 4 m: ``z_1 = 1.5 tan 65 = 3.217``,
``h = 1.5 (tan 65 - tan 25) = 2.517``, the top centre needs
``z >= 4 + 2.5 tan 25 = 5.166``, so two circles at 3.217 and 5.734 m.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pbrcli.config import MotionConfig
from pbrcli.planning.bcylinder import BCylinder
from pbrcli.planning.errors import PlanError

FloatArray = NDArray[np.float64]


def band_edges(depression: float, beta: float) -> tuple[float, float]:
    """(upper, lower) edge depression angles (rad) of the scanning band; :class:`PlanError` if not < 90 deg."""
    upper, lower = depression - beta / 2.0, depression + beta / 2.0
    if not (lower < math.pi / 2 - 1e-6) or not (upper > -math.pi / 2 + 1e-6):
        raise PlanError(f"the scanning band ({math.degrees(upper):.1f} to {math.degrees(lower):.1f} deg below "
                        "the horizon) must stay within +-90 degrees")
    return upper, lower


def mapping_heights(cyl: BCylinder, r_m: float, depression: float, beta: float) -> FloatArray:
    """Circle heights (K,) m by the scanning-band rule (module docstring); angles in rad."""
    if not r_m > 0:
        raise PlanError(f"mapping distance r_m must be positive, got {r_m}")
    upper, lower = band_edges(depression, beta)
    z1 = cyl.z_min + r_m * math.tan(lower)
    h = r_m * (math.tan(lower) - math.tan(upper))
    z_top = cyl.z_max + (cyl.radius + r_m) * math.tan(upper)
    extra = max(0, int(math.ceil((z_top - z1) / h - 1e-9)))
    return np.asarray(z1 + h * np.arange(extra + 1), dtype=float)


def mapping_circles(cyl: BCylinder, cfg: MotionConfig, vfov: float | None = None,
                    start_azimuth: float = 0.0) -> list[FloatArray]:
    """Way points of every mapping circle, bottom first: a list of (W, 4) x, y, z (m), yaw (rad).

    ``W = cfg.waypoints_per_circle`` points a circle at azimuths
    ``start_azimuth + 2 pi (k + j / W)`` (counter-clockwise, continuing from
    circle to circle so that the transition climbs while it goes on round),
    yaw towards the axis (``azimuth + pi``, unwrapped across circles).
    ``vfov`` (rad), when given, must be at least the band ``beta``: the band
    is a part of the camera's view.
    """
    beta = math.radians(cfg.beta_deg)
    if vfov is not None and beta > vfov + 1e-9:
        raise PlanError(f"the scanning band beta = {cfg.beta_deg} deg is wider than the camera's vertical "
                        f"field of view ({math.degrees(vfov):.1f} deg)")
    heights = mapping_heights(cyl, cfg.r_m, math.radians(cfg.mapping_depression_deg), beta)
    w = cfg.waypoints_per_circle
    return [circle_waypoints(cyl, cfg.r_m, z, start_azimuth + 2.0 * math.pi * (k + np.arange(w) / w))
            for k, z in enumerate(heights)]


def circle_waypoints(cyl: BCylinder, r_m: float, z: float, azimuths: FloatArray) -> FloatArray:
    """(W, 4) way points x, y, z (m), yaw (rad) at ``azimuths`` (rad) on the circle of radius ``r_e + r_m`` at ``z``.

    Yaw looks at the axis: ``azimuth + pi``.
    """
    r_c = cyl.radius + r_m
    az = np.asarray(azimuths, dtype=float)
    return np.column_stack([cyl.centre[0] + r_c * np.cos(az), cyl.centre[1] + r_c * np.sin(az),
                            np.full(len(az), float(z)), az + math.pi])


def base_circle_z(cyl: BCylinder, cfg: MotionConfig, ground_z: float | None = None) -> float:
    """Height (m) of the base circle: ``z_min + base_circle_height``, at least ``ground_z + base_clearance``.

    ``ground_z`` (m) is the highest ground under the circle.
    """
    z = cyl.z_min + cfg.base_circle_height
    if ground_z is not None and np.isfinite(ground_z):
        z = max(z, float(ground_z) + cfg.base_clearance)
    return float(z)


def circles_with_base(cyl: BCylinder, cfg: MotionConfig, vfov: float | None = None, start_azimuth: float = 0.0,
                      ground_z: float | None = None) -> tuple[list[FloatArray], list[float]]:
    """The mapping circles with the base circle first, and each circle's gimbal depression (rad).

    With ``cfg.base_circle`` a circle at :func:`base_circle_z`, radius
    ``r_e + r_m``, camera at ``base_depression_deg``, precedes the authors'
    circles (:func:`mapping_circles`, at ``mapping_depression_deg``), which
    then continue one turn further round. Why (docs/planning.md): at the
    authors' heights and depression no view sees the rock's underside near
    the contact, whose surface faces steeply down; a view from about a metre
    above the bottom, looking nearly level, does. The base circle is left out
    when it would not be below the first authors' circle, and when the
    ground under the circle is not known (``ground_z`` None): a b-cylinder
    estimated from the points tracker can reach a metre below the ground
    (measured in a closed-loop simulation: its bottom 0.99 m low, which put
    the circle 1.5 cm above the ground), so a circle this low is flown only
    with a ground height to keep clear of.
    """
    circles = mapping_circles(cyl, cfg, vfov, start_azimuth)
    mapping = math.radians(cfg.mapping_depression_deg)
    if not cfg.base_circle or ground_z is None or not np.isfinite(ground_z):
        return circles, [mapping] * len(circles)
    z_b = base_circle_z(cyl, cfg, ground_z)
    if z_b >= circles[0][0, 2] - 1e-6:
        return circles, [mapping] * len(circles)
    base = circles[0].copy()
    base[:, 2] = z_b
    # the base circle takes the first turn: the authors' circles go on one turn further (yaw unwrapped)
    shifted = [np.column_stack([c[:, :3], c[:, 3] + 2.0 * math.pi]) for c in circles]
    return [base, *shifted], [math.radians(cfg.base_depression_deg)] + [mapping] * len(circles)
