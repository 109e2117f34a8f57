"""Reconstruction stages on synthetic data: pairing, mapping windows, TSDF, cleaning, quality."""

from __future__ import annotations

import numpy as np
import pytest

from pbrcli.geometry.camera import CameraModel
from pbrcli.io.clouds import Cloud
from pbrcli.reconstruction.clean import BCylinder, CloudCleaner, outlier_mask, voxel_downsample
from pbrcli.reconstruction.frames import (
    CameraPoses,
    in_windows,
    mapping_windows,
    pair_by_stamp,
    sees_cylinder,
)
from pbrcli.reconstruction.quality import measure
from pbrcli.reconstruction.rgbd import TsdfIntegrator, clean_depth
from pbrcli.reconstruction.synthetic import Renderer, circle_poses, look_at, make_scene


def test_pairing_one_to_one_and_counts() -> None:
    color = np.array([0.00, 0.10, 0.20, 0.30, 0.40])
    depth = np.array([0.005, 0.105, 0.25, 0.301, 0.302, 0.9])
    p = pair_by_stamp(color, depth, 0.02)
    pairs = set(zip(p.color_index.tolist(), p.depth_index.tolist(), strict=True))
    # 0.25 is 0.05 from both neighbours: unpaired; 0.301 and 0.302 compete for 0.30: the closer wins.
    assert pairs == {(0, 0), (1, 1), (3, 3)}
    assert p.unpaired_color == 2 and p.unpaired_depth == 3


def test_pairing_unsorted_colour_and_empty() -> None:
    p = pair_by_stamp(np.array([0.2, 0.0, 0.1]), np.array([0.0, 0.1, 0.2]), 0.001)
    np.testing.assert_array_equal(p.color_index, [1, 2, 0])
    e = pair_by_stamp(np.array([]), np.array([1.0, 2.0]), 0.1)
    assert len(e) == 0 and e.unpaired_depth == 2


def test_mapping_windows() -> None:
    events = [
        {"t": 1.0, "kind": "motion", "from": "search", "to": "estimation", "target": 3},
        {"t": 5.0, "kind": "motion", "from": "estimation", "to": "mapping", "target": 3},
        {"t": 6.0, "kind": "target_update", "id": 3},
        {"t": 9.0, "kind": "motion", "from": "mapping", "to": "search", "target": None},
        {"t": 12.0, "kind": "motion", "from": "search", "to": "mapping", "target": 4},
        {"t": 20.0, "kind": "motion", "from": "search", "to": "mapping", "target": 3},
    ]
    assert mapping_windows(events, 3) == [(5.0, 9.0), (20.0, float("inf"))]
    assert mapping_windows(events, 4) == [(12.0, 20.0)]
    assert mapping_windows(events, 7) == []
    np.testing.assert_array_equal(in_windows(np.array([4.9, 5.0, 9.0, 9.1, 25.0]), [(5.0, 9.0), (20.0, np.inf)]),
                                  [False, True, True, False, True])


def test_camera_poses_apply_extrinsic() -> None:
    poses = np.array([[0.0, 0, 0, 0, 0, 0, 0, 1], [1.0, 2, 0, 0, 0, 0, 0, 1]])
    T_b_c = np.eye(4)
    T_b_c[:3, 3] = [0.1, 0, 0]
    cp = CameraPoses(poses, T_b_c, max_gap_s=2.0)
    T = cp.at(0.5)
    assert T is not None
    np.testing.assert_allclose(T[:3, 3], [1.1, 0, 0])
    assert cp.at(1.5) is None
    _, ok = cp.many(np.array([0.0, 0.5, 3.0]))
    np.testing.assert_array_equal(ok, [True, True, False])


def test_sees_cylinder() -> None:
    cam = CameraModel.from_fov(160, 120, 60)
    cyl = BCylinder((0.0, 0.0), 0.0, 1.0, 0.5)
    toward = look_at(np.array([3.0, 0, 2]), np.array([0.0, 0, 0.5]))
    away = look_at(np.array([3.0, 0, 2]), np.array([6.0, 0, 0.5]))
    far = look_at(np.array([30.0, 0, 2]), np.array([0.0, 0, 0.5]))
    np.testing.assert_array_equal(sees_cylinder(np.array([toward, away, far]), cam, cyl, 0.3, 8.0),
                                  [True, False, False])


def test_clean_depth_drops_invalid() -> None:
    d = np.array([[np.nan, 0.1, 1.0], [np.inf, 9.0, 3.0]], dtype=np.float32)
    np.testing.assert_array_equal(clean_depth(d, 0.3, 8.0), [[0, 0, 1.0], [0, 0, 3.0]])


@pytest.fixture(scope="module")
def scene_frames() -> tuple:
    rng = np.random.default_rng(0)
    scene = make_scene(rng)
    cam = CameraModel.from_fov(160, 120, 70)
    poses = circle_poses(np.zeros(2), 2.1, (1.2, 2.0), 12, 0.3)
    r = Renderer(scene, cam)
    return scene, cam, poses, [r.render(T) for T in poses]


def test_tsdf_reconstructs_the_true_surface(scene_frames: tuple) -> None:
    scene, cam, poses, frames = scene_frames
    tsdf = TsdfIntegrator(cam, 0.02, 4.0, 0.3, 4.0)
    for (c, d), T in zip(frames, poses, strict=True):
        assert tsdf.step(c, d, T) > 0
    cloud = tsdf.extract()
    # The legacy ScalableTSDFVolume of Open3D 0.20 returns nothing: an empty result must fail here.
    assert len(cloud) > 10000
    assert cloud.colors is not None and cloud.colors.std() > 10  # the texture came through
    q = measure(cloud.points, scene.vertices, scene.triangles, scene.rock_triangles, 0.0,
                np.random.default_rng(1), tolerance=0.03, region=(np.zeros(2), 1.2), n_samples=5000)
    assert q.accuracy < 0.004  # a fifth of a 2 cm voxel: no half-pixel bias
    assert q.completeness > 0.95 and q.base_completeness > 0.9


def test_tsdf_all_depth_invalid_integrates_nothing(scene_frames: tuple) -> None:
    _, cam, poses, frames = scene_frames
    tsdf = TsdfIntegrator(cam, 0.02, 4.0, 0.3, 4.0)
    assert tsdf.step(frames[0][0], np.full((120, 160), np.nan, np.float32), poses[0]) == 0
    assert len(tsdf.extract()) == 0


def test_quality_detects_a_shifted_cloud(scene_frames: tuple) -> None:
    scene = scene_frames[0]
    from pbrcli.reconstruction.quality import sample_surface

    truth = sample_surface(scene.vertices, scene.triangles, 50000, np.random.default_rng(2))
    good = measure(truth, scene.vertices, scene.triangles, scene.rock_triangles, 0.0, np.random.default_rng(3))
    bad = measure(truth + [0.0, 0.0, 0.05], scene.vertices, scene.triangles, scene.rock_triangles, 0.0,
                  np.random.default_rng(3))
    assert good.accuracy < 1e-4 and bad.accuracy > 0.02
    assert bad.completeness < good.completeness


def test_cleaner_crops_filters_and_downsamples() -> None:
    rng = np.random.default_rng(0)
    inside = rng.uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0], (5000, 3))
    outside = rng.uniform([3.0, 3.0, 0.0], [4.0, 4.0, 1.0], (500, 3))
    stray = np.array([[0.0, 0.0, 1.4]])  # inside the margin but alone: an outlier
    pts = np.concatenate([inside, outside, stray])
    cloud = Cloud(pts, np.full((len(pts), 3), 100, np.uint8))
    res = CloudCleaner(0.5, 20, 2.0, 0.05).step(cloud, BCylinder((0.0, 0.0), 0.0, 1.0, 0.8))
    assert res.n_cropped == 5001 and res.n_outliers >= 1
    assert not np.any(np.all(res.dense.points == stray, axis=1))
    assert len(res.compact) < len(res.dense)
    keys = np.floor(res.compact.points / 0.05).astype(int)
    assert len(np.unique(keys, axis=0)) == len(keys)  # one point per voxel


def test_voxel_downsample_centroid_and_colour() -> None:
    c = Cloud(np.array([[0.01, 0.01, 0.01], [0.03, 0.03, 0.03], [0.2, 0, 0]]),
              np.array([[0, 0, 0], [100, 200, 50], [7, 7, 7]], np.uint8))
    d = voxel_downsample(c, 0.05)
    assert len(d) == 2
    i = int(np.argmin(d.points[:, 0]))
    np.testing.assert_allclose(d.points[i], [0.02, 0.02, 0.02])
    assert d.colors is not None
    np.testing.assert_array_equal(d.colors[i], [50, 100, 25])


def test_outlier_mask_small_cloud_keeps_all() -> None:
    assert outlier_mask(np.zeros((5, 3)), 20, 2.0).all()


def test_tsdf_region_integrates_only_the_target(scene_frames: tuple) -> None:
    _, cam, poses, frames = scene_frames
    region = BCylinder((0.0, 0.0), -0.2, 1.2, 1.0)
    full, cut = TsdfIntegrator(cam, 0.02, 4.0, 0.3, 4.0), TsdfIntegrator(cam, 0.02, 4.0, 0.3, 4.0, region=region)
    for (c, d), T in zip(frames, poses, strict=True):
        full.step(c, d, T)
        cut.step(c, d, T)
    a, b = full.extract(), cut.extract()
    assert len(b) < 0.8 * len(a)
    assert region.enlarged(0.08 + 0.02).contains(b.points).all()
    inner = BCylinder((0.0, 0.0), 0.0, 1.0, 0.8)
    n_a, n_b = inner.contains(a.points).sum(), inner.contains(b.points).sum()
    assert abs(int(n_a) - int(n_b)) < 0.02 * n_a  # the target itself is untouched
