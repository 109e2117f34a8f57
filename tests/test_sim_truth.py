"""Ground truth of simulated rocks: mass properties and minimum tipping angles with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pbrcli.sim.shapes import box, cylinder, sphere_grid, superquadric
from pbrcli.sim.truth import basal_contact, bounding_cylinder, rock_truth


def test_box_standing_on_its_face() -> None:
    v, t = box((0.5, 0.5, 1.5))
    rt = rock_truth(v, t)
    assert rt.volume == pytest.approx(0.375, rel=1e-12)
    np.testing.assert_allclose(rt.centre_of_mass, [0.0, 0.0, 0.75], atol=1e-12)
    assert math.degrees(rt.tipping.alpha) == pytest.approx(math.degrees(math.atan(0.25 / 0.75)), abs=1e-9)
    assert math.degrees(rt.tipping.alpha) == pytest.approx(18.43, abs=0.01)
    assert rt.contact_z == 0.0 and len(rt.contact_xy) == 4


def test_cylinder_alpha_is_the_inscribed_polygon_edge() -> None:
    n, r, h = 256, 0.3, 1.2
    v, t = cylinder(r, h, n)
    rt = rock_truth(v, t)
    # The prism's volume and the nearest edge distance of its regular n-gon base.
    assert rt.volume == pytest.approx(0.5 * n * r * r * math.sin(2 * math.pi / n) * h, rel=1e-9)
    assert rt.tipping.alpha == pytest.approx(math.atan(r * math.cos(math.pi / n) / (h / 2)), abs=1e-9)
    assert rt.tipping.plumb_inside


def test_leaning_box_tips_towards_its_lean() -> None:
    # A 0.5 x 0.5 x 1.5 m box sheared so that its top is 0.2 m further along +x:
    # the centre of mass moves 0.1 m towards +x and stays 0.75 m high.
    v, t = box((0.5, 0.5, 1.5))
    v = v.copy()
    v[v[:, 2] > 1.0, 0] += 0.2
    rt = rock_truth(v, t)
    assert rt.volume == pytest.approx(0.375, rel=1e-12)
    assert rt.centre_of_mass[0] == pytest.approx(0.1, abs=1e-12)
    assert rt.tipping.alpha == pytest.approx(math.atan((0.25 - 0.1) / 0.75), abs=1e-9)
    assert rt.tipping.direction == pytest.approx(0.0, abs=1e-9)


def test_yawed_box_keeps_alpha_and_turns_its_direction() -> None:
    v, t = box((0.5, 0.8, 1.5))
    a = math.radians(30.0)
    R = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    rt = rock_truth(v @ R.T, t)
    assert rt.tipping.alpha == pytest.approx(math.atan(0.25 / 0.75), abs=1e-9)
    d = math.degrees(rt.tipping.direction)
    assert min(abs(d - 30.0), abs(d + 150.0)) < 1e-6  # across the short side, rotated by the yaw


def test_ellipsoid_volume_and_centre() -> None:
    rng = np.random.default_rng(0)
    v = superquadric((0.6, 0.4, 0.5), (1.0, 1.0), rng, noise=0.0, n_lat=64, n_lon=128)
    _, _, t = sphere_grid(64, 128)
    rt = rock_truth(v + [0.0, 0.0, 0.5], t)
    assert rt.volume == pytest.approx(4.0 / 3.0 * math.pi * 0.6 * 0.4 * 0.5, rel=2e-3)
    np.testing.assert_allclose(rt.centre_of_mass, [0.0, 0.0, 0.5], atol=1e-9)


def test_basal_contact_and_bounding_cylinder() -> None:
    v, _ = box((1.0, 0.4, 2.0))
    xy, z0 = basal_contact(v + [1.0, 2.0, 3.0])
    assert z0 == 3.0 and len(xy) == 4
    cyl = bounding_cylinder(v + [1.0, 2.0, 3.0], 3.0)
    assert cyl["centre"] == pytest.approx([1.0, 2.0])
    assert cyl["radius"] == pytest.approx(math.hypot(0.5, 0.2))
    assert (cyl["z_min"], cyl["z_max"]) == (3.0, 5.0)
