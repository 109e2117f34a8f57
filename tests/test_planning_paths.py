"""B-cylinder fit, lawn-mower, estimation circle and the mapping heights rule on hand-worked examples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pbrcli.config import MotionConfig
from pbrcli.geometry.camera import CameraModel
from pbrcli.planning.bcylinder import BCylinder, fit_b_cylinder
from pbrcli.planning.errors import PlanError
from pbrcli.planning.estimation import estimation_circle
from pbrcli.planning.lawnmower import check_polygon, footprint_spacing, lawnmower, lawnmower_yaw
from pbrcli.planning.mapping import mapping_circles, mapping_heights


def test_b_cylinder_h1_wins_for_a_compact_cloud() -> None:
    # Eight box corners: mean 0, std 1 in x, y, z. H1: radius sqrt(2), z in [-1, 1];
    # H2: radius 3, z in [-3, 3]. The intersection is H1.
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    cyl = fit_b_cylinder(corners + [5.0, -2.0, 10.0])
    assert cyl.centre == pytest.approx((5.0, -2.0))
    assert cyl.radius == pytest.approx(math.sqrt(2))
    assert (cyl.z_min, cyl.z_max) == pytest.approx((9.0, 11.0))


def test_b_cylinder_h2_trims_outliers() -> None:
    # 1000 points at the origin plus/minus 0.1 (std ~0.1) and one far outlier: H1 reaches the
    # outlier, H2 (3 std) does not.
    rng = np.random.default_rng(0)
    pts = rng.normal(0, 0.1, (1000, 3))
    pts = np.vstack([pts, [[5.0, 0.0, 5.0]]])
    cyl = fit_b_cylinder(pts)
    std = pts.std(axis=0)
    c = pts.mean(axis=0)
    assert cyl.radius == pytest.approx(3 * max(std[0], std[1]))
    assert cyl.z_max == pytest.approx(c[2] + 3 * std[2])
    assert cyl.radius < 1.0 and cyl.z_max < 1.0


@pytest.mark.parametrize("kwargs", [dict(radius=0.0), dict(radius=-1.0), dict(z_max=0.0), dict(z_max=-1.0)])
def test_degenerate_b_cylinder_refused(kwargs: dict[str, float]) -> None:
    args: dict[str, float] = {"z_min": 0.0, "z_max": 1.0, "radius": 1.0} | kwargs
    with pytest.raises(PlanError):
        BCylinder((0.0, 0.0), args["z_min"], args["z_max"], args["radius"])


def test_b_cylinder_dict_round_trip_and_missing_fields() -> None:
    cyl = BCylinder((1.0, 2.0), 0.5, 3.0, 1.2)
    assert BCylinder.from_dict(cyl.to_dict()) == cyl
    with pytest.raises(PlanError, match="radius"):
        BCylinder.from_dict({"centre": [0, 0], "z_min": 0, "z_max": 1})


def test_estimation_circle_geometry() -> None:
    # UAV at 15 m, centre at z = 1 m, gamma0 = 45 deg: radius 14 m; UAV due north-east.
    c = np.array([10.0, 20.0, 1.0])
    uav = np.array([10.0 + 30.0, 20.0 + 30.0, 15.0])
    kp = estimation_circle(c, uav, math.radians(45), 25, 1.0)
    assert kp.shape == (25, 4)
    r = np.hypot(kp[:, 0] - 10, kp[:, 1] - 20)
    assert np.allclose(r, 14.0)
    assert np.allclose(kp[:, 2], 15.0)
    # Starts on the UAV's azimuth (45 deg), ends after one full turn at the same point.
    assert np.allclose(kp[0, :2], [10 + 14 / math.sqrt(2), 20 + 14 / math.sqrt(2)])
    assert np.allclose(kp[-1, :2], kp[0, :2])
    # Yaw points at the axis, and C_e is seen 45 deg below the horizon.
    to_axis = np.arctan2(20 - kp[:, 1], 10 - kp[:, 0])
    assert np.allclose(np.cos(kp[:, 3] - to_axis), 1.0)
    assert np.allclose(np.degrees(np.arctan2(kp[:, 2] - 1.0, r)), 45.0)
    # Unwrapped yaw: one turn is 2 pi.
    assert kp[-1, 3] - kp[0, 3] == pytest.approx(2 * math.pi)


def test_estimation_below_the_target_refused() -> None:
    with pytest.raises(PlanError, match="above"):
        estimation_circle([0, 0, 20.0], [5, 0, 15.0], math.radians(45), 25, 1.0)


def test_heights_rule_worked_example() -> None:
    # docs/planning.md: delta 45, beta 40, r_m 1.5, radius 1, z 0..4.
    cyl = BCylinder((0.0, 0.0), 0.0, 4.0, 1.0)
    z = mapping_heights(cyl, 1.5, math.radians(45), math.radians(40))
    t65, t25 = math.tan(math.radians(65)), math.tan(math.radians(25))
    assert z == pytest.approx([1.5 * t65, 1.5 * t65 + 1.5 * (t65 - t25)])
    assert z == pytest.approx([3.2168, 5.7341], abs=1e-4)
    # A short rock: one circle sees bottom and top centre at once.
    low = mapping_heights(BCylinder((0.0, 0.0), 0.0, 1.0, 1.0), 1.5, math.radians(45), math.radians(40))
    assert len(low) == 1
    # Tall rock: the last circle is the first that sees the top centre, the one before does not.
    tall = BCylinder((0.0, 0.0), 0.0, 12.0, 1.0)
    zt = mapping_heights(tall, 1.5, math.radians(45), math.radians(40))
    need = 12.0 + 2.5 * t25
    assert zt[-1] >= need > zt[-2]


def test_mapping_circles_radius_yaw_and_count() -> None:
    cfg = MotionConfig()
    cyl = BCylinder((3.0, -4.0), 0.0, 4.0, 1.0)
    circles = mapping_circles(cyl, cfg, vfov=math.radians(50), start_azimuth=0.3)
    assert len(circles) == 2
    for k, c in enumerate(circles):
        assert c.shape == (15, 4)
        assert np.allclose(np.hypot(c[:, 0] - 3, c[:, 1] + 4), 2.5)
        to_axis = np.arctan2(-4 - c[:, 1], 3 - c[:, 0])
        assert np.allclose(np.cos(c[:, 3] - to_axis), 1.0)
        assert np.allclose(c[0, 3], 0.3 + math.pi + 2 * math.pi * k)
    with pytest.raises(PlanError, match="field of view"):
        mapping_circles(cyl, cfg, vfov=math.radians(30))


def test_footprint_spacing_hand_worked() -> None:
    # 640x480, hfov 60: tan(h/2) = 0.57735, tan(v/2) = 240 / 554.26 = 0.43301.
    cam = CameraModel.from_fov(640, 480, 60.0)
    d = math.radians(60)
    width = 2 * 0.57735 * 15 / (math.sin(d) + 0.43301 * math.cos(d))
    assert footprint_spacing(cam, 15.0, d, 0.3) == pytest.approx(0.7 * width, rel=1e-4)
    assert footprint_spacing(cam, 15.0, d, 0.3) == pytest.approx(11.20, abs=0.01)


def test_lawnmower_over_a_rectangle() -> None:
    # 100 x 40 m, spacing 10: 4 lines at y = 5, 15, 25, 35 along x (the longest edge).
    kp = lawnmower([[0, 0], [100, 0], [100, 40], [0, 40]], 15.0, 10.0)
    assert kp.shape == (8, 3)
    assert np.allclose(kp[:, 1], [5, 5, 15, 15, 25, 25, 35, 35])
    assert np.allclose(kp[:, 0], [0, 100, 100, 0, 0, 100, 100, 0])
    assert np.allclose(kp[:, 2], 15.0)
    yaw = lawnmower_yaw(kp)[:, 3]
    # along +x, then -x after a left turn (+pi), then +x after a right turn (back by -pi).
    assert yaw == pytest.approx([0, 0, math.pi, math.pi, 0, 0, math.pi, math.pi])


def test_lawnmower_clips_to_a_triangle() -> None:
    kp = lawnmower([[0, 0], [100, 0], [0, 100]], 10.0, 10.0, heading=0.0)
    # The line at y = 5 spans x in [0, 95]; every end lies on the triangle.
    assert np.allclose(sorted(kp[:2, 0]), [0, 95])
    assert np.all(kp[:, 0] + kp[:, 1] <= 100 + 1e-9)


@pytest.mark.parametrize("poly", [
    [[0, 0], [1, 1]],  # two points
    [[0, 0], [10, 10], [10, 0], [0, 10]],  # bow tie
    [[0, 0], [1, 0], [2, 0]],  # zero area
    [[0, 0], [10, 0], [10, 10], [5, 0], [0, 10]],  # a vertex touching a non-adjacent edge
])
def test_bad_regions_refused(poly: list[list[float]]) -> None:
    with pytest.raises(PlanError):
        check_polygon(poly)


def _point_in_or_on(poly: np.ndarray, p: np.ndarray, tol: float = 1e-6) -> bool:
    """Even-odd test, points on an edge counted inside."""
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    if np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)) <= tol:
        return True
    inside = False
    for (x1, y1), (x2, y2) in zip(a, b, strict=True):
        if (y1 > p[1]) != (y2 > p[1]) and p[0] < x1 + (p[1] - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


@pytest.mark.parametrize("seed", range(8))
def test_lawnmower_on_random_convex_regions(seed: int) -> None:
    rng = np.random.default_rng(seed)
    # One vertex in each of k equal sectors: convex, around its centre, never a sliver.
    k = int(rng.integers(3, 10))
    ang = 2 * math.pi * (np.arange(k) + rng.uniform(0.2, 0.8, k)) / k
    r = rng.uniform(50, 200)
    poly = np.column_stack([r * np.cos(ang), r * np.sin(ang)]) + rng.uniform(-1000, 1000, 2)
    spacing = rng.uniform(5, 30)
    heading = rng.uniform(-math.pi, math.pi)
    kp = lawnmower(poly, 12.0, spacing, heading)
    # Every line end lies on the region's boundary.
    assert all(_point_in_or_on(poly, p, 1e-6) for p in kp[:, :2])
    # Lines run along the heading, neighbouring lines exactly one spacing apart.
    d = np.array([math.cos(heading), math.sin(heading)])
    n = np.array([-d[1], d[0]])
    for i in range(0, len(kp), 2):
        seg = kp[i + 1, :2] - kp[i, :2]
        assert abs(seg @ n) < 1e-6
    offsets = kp[::2, :2] @ n
    assert np.allclose(np.abs(np.diff(offsets)), spacing)
    # The outer lines lie at most half a spacing (plus the rounding leftover) inside the region.
    w = poly @ n
    assert offsets.min() - w.min() <= spacing and w.max() - offsets.max() <= spacing


def test_long_simple_ring_accepted_and_a_swap_refused() -> None:
    a = np.linspace(0, 2 * math.pi, 600, endpoint=False)
    ring = np.column_stack([500 * np.cos(a), 500 * np.sin(a)])
    assert len(check_polygon(np.vstack([ring, ring[:1]]))) == 600  # closing vertex dropped
    bad = ring.copy()
    bad[[10, 300]] = bad[[300, 10]]
    with pytest.raises(PlanError, match="not simple"):
        check_polygon(bad)


def test_mapping_from_above_a_tall_rock_never_enters_it() -> None:
    from pbrcli.planning.plans import plan_mapping

    tall = BCylinder((0.0, 0.0), 0.0, 14.0, 1.0)
    for uav in ([0.0, 0.0, 20.0], [0.5, 0.2, 20.0], [30.0, 0.0, 20.0]):
        plan = plan_mapping(tall, uav, MotionConfig(), math.radians(60))
        pos = plan.trajectory.sample(np.linspace(0.0, plan.duration, 20000))[0]
        inside = (np.hypot(pos[:, 0], pos[:, 1]) <= tall.radius + 0.5) & (pos[:, 2] <= tall.z_max + 0.5)
        assert not inside.any()
        assert np.allclose(pos[0], uav)
