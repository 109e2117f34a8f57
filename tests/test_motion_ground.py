"""The ground from a downward rangefinder: points, the coarse ground at a rock, the ground under a circle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pbrcli.data import RangeReading
from pbrcli.motion.ground import ground_at_axis, ground_point, ground_under_circle


def _q(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.array([*(a * math.sin(angle / 2)), math.cos(angle / 2)])


def test_a_level_uav_measures_straight_down_and_a_tilted_one_along_its_body_axis() -> None:
    p = np.array([1.0, 2.0, 10.0])
    reading = RangeReading(0.0, 8.0, 0.1, 40.0)
    level, yawed = ground_point(p, [0, 0, 0, 1], reading), ground_point(p, _q((0, 0, 1), 1.0), reading)
    # yaw does not move the point; a 30 deg roll about x tilts the beam towards +y
    assert level is not None and yawed is not None
    assert np.allclose(level, [1.0, 2.0, 2.0]) and np.allclose(yawed, [1.0, 2.0, 2.0])
    tilted = ground_point(p, _q((1, 0, 0), math.radians(30)), reading)
    assert tilted is not None and np.allclose(tilted, [1.0, 2.0 + 8 * math.sin(math.radians(30)),
                                                       10.0 - 8 * math.cos(math.radians(30))])


@pytest.mark.parametrize("r", [math.inf, -math.inf, 0.05, 41.0])
def test_no_return_or_out_of_limits_is_no_ground(r: float) -> None:
    assert ground_point(np.zeros(3), [0, 0, 0, 1], RangeReading(0.0, r, 0.1, 40.0)) is None


def _ring(radius: float, n: int, z: object) -> np.ndarray:
    az = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    xy = np.column_stack([radius * np.cos(az), radius * np.sin(az)])
    zz = z(xy) if callable(z) else np.full(n, float(z))  # type: ignore[arg-type]
    return np.column_stack([xy, zz])


def test_the_coarse_ground_at_the_axis_is_the_plane_through_the_ring() -> None:
    rng = np.random.default_rng(0)
    slope = _ring(15.0, 300, lambda xy: 1.0 + 0.1 * xy[:, 0] - 0.05 * xy[:, 1])
    slope[:, 2] += rng.normal(0.0, 0.05, len(slope))
    slope[::25, 2] += 6.0  # readings off other rocks' tops
    rock_top = np.array([[0.2, 0.1, 5.0]] * 50)  # inside the rock: not ground
    g = ground_at_axis(np.vstack([slope, rock_top]), (0.0, 0.0), 1.5, 25.0, 30)
    # the twelve outliers all left out (a 3-sigma cut may take a regular reading or two with them)
    assert g is not None and abs(g.z - 1.0) < 0.03 and 280 <= g.readings <= 300 - 12 and g.rms < 0.07
    assert ground_at_axis(slope[:20], (0.0, 0.0), 1.5, 25.0, 30) is None  # too few
    line = np.column_stack([np.linspace(-10, 10, 100), np.zeros(100), np.zeros(100)])
    assert ground_at_axis(line, (0.0, 5.0), 1.0, 25.0, 30) is None  # a line says nothing of the slope across it


def test_the_ground_under_a_circle_is_its_highest_bin_median() -> None:
    ring = _ring(3.0, 360, lambda xy: 0.2 * xy[:, 0] / 3.0)  # -0.2 to +0.2 m round the circle
    ring[0, 2] = 2.0  # one reading off the rock's flank
    g = ground_under_circle(ring, (0.0, 0.0), 3.0, 0.75, 30, 270.0)
    assert not isinstance(g, str)
    assert 0.19 < g.z < 0.2 and g.readings == 360 and g.coverage_deg == 360.0
    assert "120 deg" in str(ground_under_circle(ring[:120], (0.0, 0.0), 3.0, 0.75, 30, 270.0))
    assert "0 rangefinder readings" in str(ground_under_circle(ring, (10.0, 0.0), 3.0, 0.75, 30, 270.0))
