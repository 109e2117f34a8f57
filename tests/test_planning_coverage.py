"""Coverage of the b-cylinder by the scanning band, on hand-worked views."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pbrcli.config import MotionConfig
from pbrcli.planning.bcylinder import BCylinder
from pbrcli.planning.coverage import coverage, seen_by_views
from pbrcli.planning.mapping import mapping_circles
from pbrcli.planning.plans import plan_mapping

D, B, H = math.radians(45), math.radians(40), math.radians(60)
CYL = BCylinder((0.0, 0.0), 0.0, 4.0, 1.0)


def test_one_view_sees_the_band_on_the_near_surface() -> None:
    # Camera 1.5 m from the surface at z = 3.2168 looking at the axis: on the nearest
    # vertical line of the surface the band spans z - 1.5 tan 65 .. z - 1.5 tan 25 = 0 .. 2.517.
    z = 1.5 * math.tan(math.radians(65))
    view = np.array([[2.5, 0.0, z, math.pi]])
    heights = np.linspace(0.0, 4.0, 401)
    line = np.column_stack([np.ones_like(heights), np.zeros_like(heights), heights])
    normals = np.tile([1.0, 0.0, 0.0], (len(heights), 1))
    seen = seen_by_views(line, normals, view, D, B, H)
    top = z - 1.5 * math.tan(math.radians(25))
    assert np.array_equal(seen, heights <= top + 1e-9)
    # The far side never faces the camera.
    assert not seen_by_views(line * [-1, 1, 1], -normals, view, D, B, H).any()
    # Looking away (yaw 0), nothing is seen.
    assert not seen_by_views(line, normals, view * [1, 1, 1, 0], D, B, H).any()
    # Within range: the farthest seen point (z = 0) is 1.5 / cos 65 = 3.55 m away.
    assert np.array_equal(seen_by_views(line, normals, view, D, B, H, max_range=3.6), seen)
    ranged = seen_by_views(line, normals, view, D, B, H, max_range=3.0)
    dist = np.hypot(1.5, z - heights)
    assert np.array_equal(ranged, seen & (dist <= 3.0)) and ranged.sum() < seen.sum()


def test_facing_limit_of_one_view() -> None:
    # The surface faces a camera at radius 2.5 only where 2.5 cos(phi) > 1 (|phi| < 66.4 deg).
    phi = np.radians(np.arange(-90, 91, 1.0))
    z0 = 0.5
    pts = np.column_stack([np.cos(phi), np.sin(phi), np.full_like(phi, z0)])
    nrm = np.column_stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)])
    # A camera level with the points and a band and field of view of almost 180 degrees:
    # only the facing test can hide a point.
    seen = seen_by_views(pts, nrm, np.array([[2.5, 0.0, z0, math.pi]]), 0.0, math.radians(178),
                         math.radians(179))
    assert np.array_equal(seen, 2.5 * np.cos(phi) > 1.0)


def test_mapping_circles_cover_side_and_base_fully() -> None:
    plan = plan_mapping(CYL, [14.0, 0.0, 15.0], MotionConfig(), H)
    assert plan.coverage is not None
    assert plan.coverage.side == 1.0 and plan.coverage.base == 1.0


def test_without_the_top_circle_the_top_is_missed_and_without_the_bottom_the_base() -> None:
    circles = mapping_circles(CYL, MotionConfig())
    # Dense views on each circle (every 3 degrees), yaw at the axis.
    def ring(z: float) -> np.ndarray:
        az = np.radians(np.arange(0, 360, 3.0))
        return np.column_stack([2.5 * np.cos(az), 2.5 * np.sin(az), np.full_like(az, z), az + math.pi])

    low, high = (float(c[0, 2]) for c in circles)
    only_low = coverage(CYL, ring(low), D, B, H)
    # The low circle sees 0 .. 2.517 m of the 4 m side: ~63 %, and all of the base.
    assert only_low.side == pytest.approx(2.5173 / 4.0, abs=0.03)
    assert only_low.base == 1.0
    only_high = coverage(CYL, ring(high), D, B, H)
    assert only_high.base == 0.0
    both = coverage(CYL, np.vstack([ring(low), ring(high)]), D, B, H)
    assert both.side == 1.0 and both.base == 1.0
