"""The particle arithmetic of 3D points tracking: generation, depth range, weights, resampling, statistics."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.stats import multivariate_normal

from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import invert
from pbrcli.perception.particles import (
    box_coordinates,
    depth_range_from_ground,
    enlarge_box,
    generate_points,
    mixture_weights,
    near_edge,
    observation_weights,
    project,
    project_T,
    systematic_resample,
    update_points,
)
from pbrcli.perception.targets import differential_entropy, gaussian_kld, gaussian_of

CAM = CameraModel.from_fov(640, 480, 60.0)


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera optical frame -> world for a camera at ``eye`` looking at ``target`` (world z up, image y down)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


def test_generated_points_project_inside_the_box_within_the_depth_range() -> None:
    rng = np.random.default_rng(3)
    T_w_c = look_at(np.array([2.0, -4.0, 15.0]), np.array([10.0, 5.0, 0.0]))
    box = enlarge_box(np.array([200.0, 150.0, 260.0, 230.0]), 30.0, CAM.width, CAM.height)
    pts = generate_points(T_w_c, CAM, box, 3000, 4.0, 11.0, rng)
    assert pts.shape == (3000, 3)
    p_c = (pts - T_w_c[:3, 3]) @ T_w_c[:3, :3]
    assert np.all(p_c[:, 2] >= 4.0 - 1e-9) and np.all(p_c[:, 2] <= 11.0 + 1e-9)
    # the depth draw covers its range (uniform): both ends are approached
    assert p_c[:, 2].min() < 4.1 and p_c[:, 2].max() > 10.9
    uv, in_front = project(invert(T_w_c), CAM, pts)
    assert np.all(in_front)
    eps = 1e-6
    assert np.all((uv[:, 0] >= box[0] - eps) & (uv[:, 0] <= box[2] + eps))
    assert np.all((uv[:, 1] >= box[1] - eps) & (uv[:, 1] <= box[3] + eps))
    # and they are spread over the box, not piled on its centre
    assert np.ptp(uv[:, 0]) > 0.6 * (box[2] - box[0]) and np.ptp(uv[:, 1]) > 0.6 * (box[3] - box[1])


def test_enlarge_box_clips_to_the_image() -> None:
    np.testing.assert_allclose(enlarge_box(np.array([10.0, 100.0, 300.0, 470.0]), 30.0, 640, 480),
                               [0.0, 70.0, 330.0, 479.0])


def test_edge_check_drops_boxes_closer_than_the_margin() -> None:
    boxes = np.array([
        [5.0, 5.0, 100.0, 100.0],       # exactly 5 px from left and top: kept
        [4.9, 50.0, 100.0, 100.0],      # too close to the left
        [50.0, 50.0, 634.0, 100.0],     # 5 px from the right border (column 639): kept
        [50.0, 50.0, 634.5, 100.0],     # too close to the right
        [50.0, 50.0, 100.0, 474.5],     # too close to the bottom (row 479)
    ])
    assert near_edge(boxes, 5.0, 640, 480).tolist() == [False, True, False, True, True]


def test_depth_range_from_the_ground_matches_the_slab_geometry() -> None:
    # camera 15 m above the ground, looking 60 deg below the horizon: the central ray
    # meets the height z at camera depth (15 - z) / sin(60 deg)
    eye = np.array([0.0, 0.0, 15.0])
    T_w_c = look_at(eye, eye + np.array([math.cos(math.radians(60)), 0.0, -math.sin(math.radians(60))]))
    centre = np.array([[CAM.cx, CAM.cy]] * 4)  # a box shrunk to the principal point
    d_min, d_max, derived = depth_range_from_ground(T_w_c, CAM.rays(centre), 0.0, 8.0, 3.0, 0.1, 100.0)
    s = math.sin(math.radians(60))
    assert derived
    assert d_min == pytest.approx((15.0 - 8.0) / s)
    assert d_max == pytest.approx((15.0 + 3.0) / s)
    # clamped to the configured range
    d_min, d_max, derived = depth_range_from_ground(T_w_c, CAM.rays(centre), 0.0, 8.0, 3.0, 3.0, 18.0)
    assert derived and d_min == pytest.approx((15.0 - 8.0) / s) and d_max == 18.0
    # a real box: the far edge (bottom of the image is nearer) bounds the range from the corners
    box = np.array([[250.0, 180.0], [390.0, 180.0], [390.0, 300.0], [250.0, 300.0]])
    d_min_b, d_max_b, _ = depth_range_from_ground(T_w_c, CAM.rays(box), 0.0, 8.0, 3.0, 0.1, 100.0)
    assert d_min_b < (15.0 - 8.0) / s and d_max_b > (15.0 + 3.0) / s


def test_depth_range_falls_back_when_the_rays_miss_the_ground() -> None:
    eye = np.array([0.0, 0.0, 15.0])
    T_w_c = look_at(eye, eye + np.array([1.0, 0.0, 0.5]))  # looking up, far above any rock
    corners = CAM.rays(np.array([[300.0, 200.0], [340.0, 200.0], [340.0, 260.0], [300.0, 260.0]]))
    assert depth_range_from_ground(T_w_c, corners, 0.0, 8.0, 3.0, 3.0, 18.0) == (3.0, 18.0, False)


def test_observation_weights_are_the_mixture_density() -> None:
    rng = np.random.default_rng(0)
    box = np.array([100.0, 200.0, 180.0, 260.0])  # w = 80, h = 60
    uv = rng.uniform([50.0, 150.0], [250.0, 320.0], (500, 2))
    in_front = rng.random(500) > 0.1
    w = observation_weights(uv.T.copy(), in_front, box, 0.2, 0.8)
    gauss = multivariate_normal(mean=[140.0, 230.0], cov=np.diag([40.0**2, 30.0**2])).pdf(uv)
    inside = (uv[:, 0] >= 100) & (uv[:, 0] <= 180) & (uv[:, 1] >= 200) & (uv[:, 1] <= 260)
    expected = np.where(in_front, 0.2 * gauss + 0.8 * inside / (80.0 * 60.0), 0.0)
    np.testing.assert_allclose(w, expected, rtol=1e-12, atol=1e-18)
    assert inside.any() and (~inside).any()


def test_systematic_resampling_takes_floor_or_ceil_copies_and_never_zero_weights() -> None:
    rng = np.random.default_rng(5)
    m = 1000
    weights = rng.random(m) ** 4
    weights[rng.random(m) < 0.3] = 0.0
    weights[-5:] = 0.0  # trailing zeros must not break the counting
    idx = systematic_resample(weights, rng)
    assert idx.shape == (m,)
    copies = np.bincount(idx, minlength=m)
    expected = m * weights / weights.sum()
    assert np.all(copies >= np.floor(expected) - 1e-9) and np.all(copies <= np.ceil(expected) + 1e-9)
    assert np.all(copies[weights == 0.0] == 0)


def test_update_with_every_point_behind_the_camera_is_none() -> None:
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.normal(0, 0.3, 200), rng.normal(0, 0.3, 200), rng.uniform(-10, -5, 200)])
    assert update_points(pts, np.eye(4), CAM, np.array([300.0, 220.0, 340.0, 260.0]), 0.1, 0.2, 0.8, rng) is None


def test_update_pulls_the_cloud_into_the_box() -> None:
    rng = np.random.default_rng(2)
    T_w_c = np.eye(4)
    pts = generate_points(T_w_c, CAM, np.array([100.0, 100.0, 500.0, 400.0]), 2000, 5.0, 15.0, rng)
    box = np.array([300.0, 220.0, 340.0, 260.0])
    new = update_points(pts, invert(T_w_c), CAM, box, 0.1, 0.2, 0.8, rng)
    assert new is not None and new.shape == pts.shape
    (u, v), _ = project_T(np.eye(4), CAM, new.T)
    inside = (u >= 300) & (u <= 340) & (v >= 220) & (v <= 260)
    (u0, v0), _ = project_T(np.eye(4), CAM, pts.T)
    before = ((u0 >= 300) & (u0 <= 340) & (v0 >= 220) & (v0 <= 260)).mean()
    assert before < 0.15 and inside.mean() > 0.7, (before, inside.mean())


def test_gaussian_statistics_match_scipy() -> None:
    rng = np.random.default_rng(4)
    A = rng.normal(size=(3, 3))
    pts = rng.normal(size=(400, 3)) @ A.T + [3.0, -1.0, 2.0]
    mean, cov = gaussian_of(np.asfortranarray(pts))
    np.testing.assert_allclose(mean, pts.mean(axis=0))
    np.testing.assert_allclose(cov, np.cov(pts.T))
    assert differential_entropy(cov) == pytest.approx(multivariate_normal(mean, cov).entropy(), rel=1e-12)
    assert differential_entropy(np.diag([1.0, 1.0, 0.0])) == -math.inf


def test_kld_closed_forms() -> None:
    c = np.array([1.0, 2.0, 3.0])
    S = np.array([[2.0, 0.3, 0.1], [0.3, 1.0, 0.2], [0.1, 0.2, 0.5]])
    assert gaussian_kld(c, S, c, S) == pytest.approx(0.0, abs=1e-12)
    # isotropic: N(0, a I) || N(d, b I) = 1/2 (3a/b + |d|^2/b - 3 + 3 ln(b/a))
    a, b, d = 0.5, 2.0, np.array([0.3, -0.4, 1.2])
    expected = 0.5 * (3 * a / b + d @ d / b - 3 + 3 * math.log(b / a))
    assert gaussian_kld(np.zeros(3), a * np.eye(3), d, b * np.eye(3)) == pytest.approx(expected, rel=1e-12)
    # general case against the textbook formula with numpy's linear algebra
    rng = np.random.default_rng(8)
    B = rng.normal(size=(3, 3))
    S2 = B @ B.T + 0.1 * np.eye(3)
    m2 = rng.normal(size=3)
    inv = np.linalg.inv(S)
    ref = 0.5 * (np.trace(inv @ S2) + (c - m2) @ inv @ (c - m2) - 3 + math.log(np.linalg.det(S) / np.linalg.det(S2)))
    assert gaussian_kld(m2, S2, c, S) == pytest.approx(ref, rel=1e-10)
    assert gaussian_kld(m2, S2, c, np.zeros((3, 3))) == math.inf


@settings(max_examples=40, deadline=None)
@given(
    eye=st.tuples(*[st.floats(-50, 50)] * 2, st.floats(2, 40)),
    look=st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-5, 5)),
    x0=st.floats(0, 600), y0=st.floats(0, 440), w=st.floats(1, 300), h=st.floats(1, 300),
    d_min=st.floats(0.5, 20), span=st.floats(0.1, 30), seed=st.integers(0, 2**32 - 1),
)
def test_generation_geometry_holds_for_any_view(
    eye: tuple[float, float, float], look: tuple[float, float, float], x0: float, y0: float, w: float, h: float,
    d_min: float, span: float, seed: int,
) -> None:
    e, target = np.array(eye), np.array(look)
    assume(np.linalg.norm(np.cross(target - e, [0.0, 0.0, 1.0])) > 1e-3)
    T_w_c = look_at(e, target)
    box = enlarge_box(np.array([x0, y0, x0 + w, y0 + h]), 30.0, CAM.width, CAM.height)
    pts = generate_points(T_w_c, CAM, box, 200, d_min, d_min + span, np.random.default_rng(seed))
    p_c = (pts - T_w_c[:3, 3]) @ T_w_c[:3, :3]
    tol = 1e-6 * (d_min + span)
    assert np.all(p_c[:, 2] >= d_min - tol) and np.all(p_c[:, 2] <= d_min + span + tol)
    uv, in_front = project(invert(T_w_c), CAM, pts)
    assert np.all(in_front)
    assert np.all((uv[:, 0] >= box[0] - 1e-5) & (uv[:, 0] <= box[2] + 1e-5))
    assert np.all((uv[:, 1] >= box[1] - 1e-5) & (uv[:, 1] <= box[3] + 1e-5))


@settings(max_examples=60, deadline=None)
@given(weights=st.lists(st.floats(0.0, 1e6), min_size=1, max_size=300), seed=st.integers(0, 2**32 - 1))
def test_systematic_resampling_counts_for_any_weights(weights: list[float], seed: int) -> None:
    w = np.array(weights)
    assume(w.sum() > 0)
    idx = systematic_resample(w, np.random.default_rng(seed))
    copies = np.bincount(idx, minlength=len(w))
    expected = len(w) * w / w.sum()
    assert idx.shape == (len(w),) and np.all(np.diff(idx) >= 0)
    assert np.all(copies >= np.floor(expected - 1e-9)) and np.all(copies <= np.ceil(expected + 1e-9))
    assert np.all(copies[w == 0.0] == 0)


def test_box_units_path_equals_the_pixel_path() -> None:
    rng = np.random.default_rng(11)
    T_w_c = look_at(np.array([1.0, -8.0, 12.0]), np.array([0.0, 3.0, 0.0]))
    pts = rng.normal([0.0, 3.0, 0.0], 2.0, (800, 3))
    pts[:50] = T_w_c[:3, 3] - 3.0 * T_w_c[:3, 2]  # some behind the camera
    box = np.array([250.0, 180.0, 330.0, 290.0])
    T_c_w = invert(T_w_c)
    uv, front = project_T(T_c_w, CAM, pts.T)
    d, front_d = box_coordinates(T_c_w, CAM, pts.T, box)
    np.testing.assert_array_equal(front, front_d)
    np.testing.assert_allclose(d[0][front], (uv[0][front] - 290.0) / 40.0, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(d[1][front], (uv[1][front] - 235.0) / 55.0, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(mixture_weights(d, front, box, 0.2, 0.8),
                               observation_weights(uv, front, box, 0.2, 0.8), rtol=1e-9, atol=1e-20)
    assert not front[:50].any()
