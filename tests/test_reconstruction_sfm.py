"""SfM (pycolmap, CPU) from colour frames and logged poses."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from pbrcli.config import Config
from pbrcli.geometry.camera import CameraModel
from pbrcli.reconstruction.quality import distances_to_mesh
from pbrcli.reconstruction.sfm import SfmFailed, reconstruct_sfm
from pbrcli.reconstruction.synthetic import (
    Renderer,
    circle_poses,
    make_scene,
    perturb,
    smooth_pose_error,
)


def _noop(stage: str, done: int, total: int) -> None:
    pass


@pytest.fixture(scope="module")
def views() -> tuple:
    scene = make_scene(np.random.default_rng(0))
    cam = CameraModel.from_fov(320, 240, 70)
    truth = circle_poses(np.zeros(2), 2.1, (1.2, 2.0), 10, 0.3)
    r = Renderer(scene, cam)
    return scene, cam, truth, [r.render(T)[0] for T in truth]


def test_sfm_with_known_poses_lands_on_the_surface(views: tuple) -> None:
    scene, cam, truth, colors = views
    report: dict[str, Any] = {"timings_s": {}}
    cloud = reconstruct_sfm(colors, truth, cam, Config(), _noop, report)
    assert report["sfm"]["route"] == "known_poses"
    assert len(cloud) > 300
    d = distances_to_mesh(cloud.points, scene.vertices, scene.triangles)
    assert np.median(d) < 0.01, np.median(d)
    assert report["sfm"]["alignment_rms_m"] < 0.01


def test_sfm_with_drifting_poses_stays_georeferenced(views: tuple) -> None:
    scene, cam, truth, colors = views
    logged = perturb(truth, smooth_pose_error(len(truth), np.random.default_rng(1), 0.1, 0.3))
    report: dict[str, Any] = {"timings_s": {}}
    cloud = reconstruct_sfm(colors, logged, cam, Config(), _noop, report)
    d = distances_to_mesh(cloud.points, scene.vertices, scene.triangles)
    # Placement follows the logged poses (drift of about 0.1 m); the cloud must not fall apart.
    assert np.median(d) < 0.1
    assert np.linalg.norm(np.median(cloud.points, axis=0)[:2]) < 0.5


def test_sfm_without_texture_fails_with_a_reason(views: tuple) -> None:
    _, cam, truth, _ = views
    grey = [np.full((240, 320, 3), 128, np.uint8) for _ in truth]
    with pytest.raises(SfmFailed, match="no verified matches|no model|registered|no point"):
        reconstruct_sfm(grey, truth, cam, Config(), _noop, {"timings_s": {}})


def test_incremental_fallback_is_aligned_to_the_logged_positions(views: tuple,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    import pbrcli.reconstruction.sfm as sfm

    scene, cam, truth, colors = views
    monkeypatch.setattr(sfm, "MIN_POINTS", 10**9)  # as if triangulation with the logged poses had failed
    report: dict[str, Any] = {"timings_s": {}}
    cloud = reconstruct_sfm(colors, truth, cam, Config(), _noop, report)
    assert report["sfm"]["route"] == "incremental"
    assert report["sfm"]["registered"] >= 10
    assert report["sfm"]["alignment_rms_m"] < 0.05
    d = distances_to_mesh(cloud.points, scene.vertices, scene.triangles)
    assert np.median(d) < 0.02, np.median(d)


def test_umeyama_recovers_a_similarity() -> None:
    from scipy.spatial.transform import Rotation

    from pbrcli.reconstruction.sfm import umeyama

    rng = np.random.default_rng(0)
    src = rng.normal(size=(20, 3))
    R = Rotation.from_rotvec([0.3, -0.2, 1.0]).as_matrix()
    dst = 2.5 * src @ R.T + [1.0, -2.0, 3.0]
    s, R2, t = umeyama(src, dst)
    assert s == pytest.approx(2.5)
    np.testing.assert_allclose(R2, R, atol=1e-9)
    np.testing.assert_allclose(t, [1.0, -2.0, 3.0], atol=1e-9)


def test_two_sfm_reconstructions_are_identical(views: tuple) -> None:
    # Unseeded and multi-threaded, COLMAP's RANSAC gave 2883 and 2686 points on the sample RUN.
    _, cam, truth, colors = views
    a, b = (reconstruct_sfm(colors, truth, cam, Config(), _noop, {"timings_s": {}}) for _ in range(2))
    assert len(a.points) > 100
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.colors, b.colors)
