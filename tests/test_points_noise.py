"""The update's Gaussian noise (Box-Muller) and the fused update arithmetic against their plain definitions."""

from __future__ import annotations

import numpy as np
from scipy import stats

from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import invert
from pbrcli.perception.particles import (
    box_coordinates,
    gaussian_noise,
    generate_points,
    mixture_weights,
    observation_weights,
    project_T,
    systematic_copies,
    systematic_resample,
    update_points,
)

CAM = CameraModel.from_fov(640, 480, 60.0)


def test_noise_is_independent_normal_with_the_given_std() -> None:
    rng = np.random.default_rng(3)
    x = np.concatenate([gaussian_noise(2001, 0.1, rng) for _ in range(60)], axis=1)  # odd m: the half-pair path
    assert x.shape == (3, 60 * 2001) and x.dtype == np.float64
    z = x / 0.1
    for row in z:
        assert stats.kstest(row, "norm").pvalue > 1e-3
    assert abs(z.mean()) < 0.005 and abs(z.std() - 1.0) < 0.005
    # the cos and sin halves of a pair must be uncorrelated, as must the three coordinates
    corr = np.corrcoef(z)
    assert np.all(np.abs(corr - np.eye(3)) < 0.01)
    # tails: the fraction beyond 3 std is that of a normal (0.27 %)
    assert abs((np.abs(z) > 3.0).mean() - 2 * stats.norm.sf(3.0)) < 0.0006


def test_noise_is_reproducible_from_the_seed() -> None:
    a = gaussian_noise(500, 0.2, np.random.default_rng(9))
    b = gaussian_noise(500, 0.2, np.random.default_rng(9))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, gaussian_noise(500, 0.2, np.random.default_rng(10)))


def test_copies_are_the_resampling_indices_counted() -> None:
    w = np.random.default_rng(4).random(777) ** 3
    copies = systematic_copies(w, np.random.default_rng(5))
    idx = systematic_resample(w, np.random.default_rng(5))
    np.testing.assert_array_equal(np.bincount(idx, minlength=777), copies)
    assert copies.sum() == 777
    # a total weight so small that m / W overflows still resamples by the normalised weights
    tiny = w * 1e-310
    np.testing.assert_array_equal(systematic_copies(tiny, np.random.default_rng(5)), copies)


def test_update_is_noise_projection_weights_resampling() -> None:
    """update_points equals the algorithm written out step by step with the same draws."""
    rng = np.random.default_rng(6)
    T_w_c = np.eye(4)
    T_w_c[:3, 3] = [0.5, -0.2, 0.1]
    pts = generate_points(T_w_c, CAM, np.array([200.0, 150.0, 450.0, 330.0]), 1500, 4.0, 12.0, rng)
    pts[:40, 2] -= 30.0  # some points behind the camera
    box = np.array([290.0, 210.0, 350.0, 270.0])
    T_c_w = invert(T_w_c)
    state = rng.bit_generator.state
    new = update_points(pts, T_c_w, CAM, box, 0.1, 0.2, 0.8, rng)
    assert new is not None
    rng.bit_generator.state = state
    noisy = gaussian_noise(1500, 0.1, rng) + pts.T
    uv, front = project_T(T_c_w, CAM, noisy)
    w = observation_weights(uv, front, box, 0.2, 0.8)
    np.testing.assert_allclose(mixture_weights(*box_coordinates(T_c_w, CAM, noisy, box), box, 0.2, 0.8), w,
                               rtol=1e-9, atol=1e-20)
    expected = noisy[:, systematic_resample(w, rng)].T
    np.testing.assert_allclose(new, expected, rtol=0, atol=1e-12)
    assert not front[:40].any()


def test_count_inside_equals_counting_projected_pixels() -> None:
    from pbrcli.perception.particles import count_inside, project

    rng = np.random.default_rng(12)
    T_w_c = np.eye(4)
    T_w_c[:3, 3] = [0.3, -0.5, -1.0]
    pts = np.column_stack([rng.uniform(-6, 6, 3000), rng.uniform(-5, 5, 3000), rng.uniform(-4, 20, 3000)])
    boxes = np.array([[100.0, 80.0, 300.0, 260.0], [0.0, 0.0, 639.0, 479.0], [320.0, 240.0, 330.0, 250.0]])
    T_c_w = invert(T_w_c)
    uv, front = project(T_c_w, CAM, pts)
    expected = [int(((uv[:, 0] >= x0) & (uv[:, 0] <= x1) & (uv[:, 1] >= y0) & (uv[:, 1] <= y1) & front).sum())
                for x0, y0, x1, y1 in boxes]
    assert (~front).sum() > 100 and min(expected) > 0
    np.testing.assert_array_equal(count_inside(T_c_w, CAM, np.asfortranarray(pts), boxes), expected)
    assert count_inside(T_c_w, CAM, pts, np.empty((0, 4))).shape == (0,)
