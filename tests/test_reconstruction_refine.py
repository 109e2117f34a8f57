"""Pose refinement: RGB-D odometry in a pose graph anchored to the logged poses."""

from __future__ import annotations

import numpy as np
import pytest

from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import invert, transform_points
from pbrcli.reconstruction.quality import align_to_mesh, measure
from pbrcli.reconstruction.refine import (
    PoseRefiner,
    candidate_pairs,
    largest_component,
    pose_corrections,
)
from pbrcli.reconstruction.rgbd import TsdfIntegrator
from pbrcli.reconstruction.synthetic import (
    Renderer,
    circle_poses,
    make_scene,
    perturb,
    smooth_pose_error,
)


@pytest.fixture(scope="module")
def pass_() -> tuple:
    scene = make_scene(np.random.default_rng(0))
    cam = CameraModel.from_fov(160, 120, 70)
    truth = circle_poses(np.zeros(2), 2.1, (1.2, 2.0), 16, 0.3)
    r = Renderer(scene, cam)
    frames = [r.render(T) for T in truth]
    logged = perturb(truth, smooth_pose_error(len(truth), np.random.default_rng(1), 0.2, 0.5))
    return scene, cam, truth, frames, logged


def _relative_errors(truth: np.ndarray, poses: np.ndarray) -> np.ndarray:
    rel_t = np.array([invert(truth[i]) @ truth[i + 1] for i in range(len(truth) - 1)])
    rel_p = np.array([invert(poses[i]) @ poses[i + 1] for i in range(len(poses) - 1)])
    return pose_corrections(rel_t, rel_p)[0]


def _shape_quality(scene: object, cam: CameraModel, frames: list, poses: np.ndarray) -> tuple[float, float]:
    tsdf = TsdfIntegrator(cam, 0.015, 4.0, 0.3, 3.5)
    for (c, d), T in zip(frames, poses, strict=True):
        tsdf.step(c, d, T)
    pts = tsdf.extract().points
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) < 1.5]
    T = align_to_mesh(pts, scene.vertices, scene.triangles, np.random.default_rng(3))  # type: ignore[attr-defined]
    q = measure(transform_points(T, pts), scene.vertices, scene.triangles,  # type: ignore[attr-defined]
                scene.rock_triangles, 0.0, np.random.default_rng(2), region=(np.zeros(2), 1.2),  # type: ignore[attr-defined]
                n_samples=4000)
    return q.accuracy, q.completeness


def test_refinement_makes_the_frames_agree(pass_: tuple) -> None:
    scene, cam, truth, frames, logged = pass_
    res = PoseRefiner(cam, 0.3, 4.0).step([f[0] for f in frames], [f[1] for f in frames], logged)
    before = np.median(_relative_errors(truth, logged))
    after = np.median(_relative_errors(truth, res.T_w_c))
    assert after < 0.3 * before, (before, after)
    assert res.n_edges >= len(truth) - 1
    # Anchored: the refined poses stay where the log put them, give or take the drift.
    assert res.translation_correction.max() < 0.5
    s = res.summary()
    assert s["edges"] == res.n_edges and s["translation_max_m"] == pytest.approx(res.translation_correction.max())
    acc_log, comp_log = _shape_quality(scene, cam, frames, logged)
    acc_ref, comp_ref = _shape_quality(scene, cam, frames, res.T_w_c)
    assert acc_ref < 0.005 and acc_ref < acc_log
    assert comp_ref > 0.95 and comp_ref > comp_log


def test_refinement_of_exact_poses_changes_little(pass_: tuple) -> None:
    _, cam, truth, frames, _ = pass_
    res = PoseRefiner(cam, 0.3, 4.0).step([f[0] for f in frames[:6]], [f[1] for f in frames[:6]], truth[:6])
    assert np.median(res.translation_correction) < 0.01
    assert np.median(res.rotation_correction_deg) < 0.3


def test_candidate_pairs_neighbours_and_loops() -> None:
    poses = circle_poses(np.zeros(2), 2.0, (1.0, 1.5), 8, 0.0)
    chain, loops = candidate_pairs(poses, 1, 0.6, 30.0, 1)
    assert (0, 1) in chain and (0, 2) not in chain + loops
    assert (0, 8) in loops  # the same angle on the next circle, 0.5 m above
    assert not set(chain) & set(loops)
    assert all(i < j for i, j in chain + loops)


def test_single_frame_is_returned_unchanged(pass_: tuple) -> None:
    _, cam, truth, frames, _ = pass_
    res = PoseRefiner(cam, 0.3, 4.0).step([frames[0][0]], [frames[0][1]], truth[:1])
    np.testing.assert_array_equal(res.T_w_c, truth[:1])
    assert res.n_edges == 0
    assert res.connected is not None and res.connected.all()


def test_largest_component() -> None:
    m = largest_component(7, [(0, 1), (2, 3), (3, 4), (4, 2)])
    np.testing.assert_array_equal(m, [False, False, True, True, True, False, False])
    # A tie goes to the component with the lowest node.
    np.testing.assert_array_equal(largest_component(4, [(2, 3), (0, 1)]), [True, True, False, False])
    np.testing.assert_array_equal(largest_component(2, []), [True, False])


def test_frames_without_usable_overlap_are_not_connected(pass_: tuple) -> None:
    """Frames whose few depth pixels fail every odometry pair are flagged, not silently kept.

    On the sample flight the approach frames were such frames: they kept
    their logged pose, 0.4 m off the refined rest, and fusing them cost the
    rock 5 mm of accuracy (docs/reconstruction.md, table B).
    """
    _, cam, truth, frames, logged = pass_
    colors = [f[0] for f in frames[:8]]
    depths = [f[1] for f in frames[:8]]
    sparse = np.zeros_like(depths[0])
    sparse[60:64, 80:84] = depths[0][60:64, 80:84]  # 16 pixels: an approach seen from far
    res = PoseRefiner(cam, 0.3, 4.0).step([colors[0], colors[0]] + colors, [sparse, sparse] + depths,
                                          np.concatenate([logged[:1], logged[:1], logged[:8]]))
    assert res.connected is not None
    np.testing.assert_array_equal(res.connected, [False, False] + [True] * 8)
    assert res.summary()["unconnected_frames"] == 2


def test_a_result_that_converged_wrong_is_registered_again_from_the_solution(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """One odometry result 12 cm off bends the pass unless it is registered again from what the others agree on.

    Registration is replaced by exact relative poses (and a wrong one the
    first time for pair 5 -> 6), so the test checks the solving, not Open3D's odometry.
    """
    cam = CameraModel.from_fov(160, 120, 70)
    truth = circle_poses(np.zeros(2), 2.0, (1.5,), 12, 0.0)
    logged = perturb(truth, smooth_pose_error(len(truth), np.random.default_rng(4), 0.2, 0.0))
    wrong = np.eye(4)
    wrong[:3, 3] = [0.12, 0.0, 0.0]
    asked: list[tuple[tuple[int, int], np.ndarray]] = []

    def register(self: PoseRefiner, imgs: object, K: object, T_init: np.ndarray, pairs: list,
                 max_dt: float, max_dr_deg: float) -> list:
        from pbrcli.reconstruction.refine import _Odometry

        out = []
        for i, j in pairs:
            asked.append(((i, j), T_init))
            T_ji = invert(truth[j]) @ truth[i]
            if (i, j) == (5, 6) and len([a for a, _ in asked if a == (5, 6)]) == 1:
                T_ji = wrong @ T_ji
            out.append(_Odometry(i, j, T_ji, np.eye(6) * 1e6))
        return out

    monkeypatch.setattr(PoseRefiner, "_register", register)
    refiner = PoseRefiner(cam, 0.3, 4.0, log_rotation_std_deg=None)
    chain, _ = candidate_pairs(logged, refiner.neighbours, 0.0, 0.0, 0)
    first = refiner._register(None, None, logged, chain, 0.5, 10.0)
    T, kept = refiner._solve_consistent(None, None, logged, [], first)
    again = [T_init for pair, T_init in asked if pair == (5, 6)]
    assert len(again) == 2, "pair 5 -> 6 was registered once only"
    rel = _relative_errors(truth, T)
    assert rel.max() < 0.005, rel
    assert len(kept) == len(chain)
    # Without a second registration the wrong result stays: the pass is bent by centimetres.
    bent = refiner._solve(logged, [], first)
    assert _relative_errors(truth, bent).max() > 0.02


def test_a_dropped_pair_is_kept_only_where_it_alone_joins_two_large_parts() -> None:
    from pbrcli.reconstruction.refine import _bridging, _Odometry

    def odo(i: int, j: int) -> _Odometry:
        return _Odometry(i, j, np.eye(4), np.eye(6))

    # Frames 0-11 and 12-23 chained, 24-26 chained; pairs dropped: 11-12 (two parts of 12),
    # 23-24 (a part of 3), 5-6 (inside a part).
    kept = [odo(i, i + 1) for i in (*range(11), *range(12, 23), 24, 25)]
    dropped = [odo(11, 12), odo(23, 24), odo(5, 6)]
    out = _bridging(27, kept, dropped, 10)
    assert [(e.i, e.j) for e in out] == [(11, 12)]
    assert [(e.i, e.j) for e in _bridging(27, kept, dropped, 3)] == [(11, 12), (23, 24)]


def test_loop_pairs_join_two_parts_the_chain_left_apart(monkeypatch: pytest.MonkeyPatch) -> None:
    """A circle whose odometry fails cuts the chain; loop pairs to the other circle then join the parts.

    Two circles of 12 frames, 0.3 m apart in height; the chain pairs between
    them fail (as a high circle's mostly-invalid depth does), and the log
    has the second circle 0.3 m off the first: beyond ``loop_tolerance``
    (0.15 m) of the stage-1 poses, which between parts are the log's.
    Registration returns exact relative poses where the start is within the
    tolerance asked for, so the test checks the pair selection and solving.
    """
    from pbrcli.reconstruction.refine import _Odometry

    cam = CameraModel.from_fov(160, 120, 70)
    truth = circle_poses(np.zeros(2), 2.0, (1.5, 1.8), 12, 0.0)
    logged = truth.copy()
    logged[12:, :3, 3] += [0.3, 0.0, 0.0]

    def register(self: PoseRefiner, imgs: object, K: object, T_init: np.ndarray, pairs: list,
                 max_dt: float, max_dr_deg: float) -> list:
        out = []
        for i, j in pairs:
            if (i < 12) != (j < 12) and j - i <= self.neighbours:
                continue
            T_ji = invert(truth[j]) @ truth[i]
            dt, _ = pose_corrections((invert(T_init[j]) @ T_init[i])[None], T_ji[None])
            if dt[0] <= max_dt:
                out.append(_Odometry(i, j, T_ji, np.eye(6) * 1e6))
        return out

    monkeypatch.setattr(PoseRefiner, "_register", register)
    blank = [np.zeros((120, 160, 3), np.uint8)] * 24, [np.zeros((120, 160), np.float32)] * 24
    res = PoseRefiner(cam, 0.3, 4.0).step(*blank, logged)
    assert res.connected is not None and res.connected.all()
    joined = invert(res.T_w_c[0]) @ res.T_w_c[12]
    assert pose_corrections((invert(truth[0]) @ truth[12])[None], joined[None])[0][0] < 0.005
    # Held to loop_tolerance like any loop pair, the second circle is left out of the fusion.
    monkeypatch.setattr(PoseRefiner, "_split_loops", lambda self, labels, loops: (loops, []))
    res = PoseRefiner(cam, 0.3, 4.0).step(*blank, logged)
    assert res.connected is not None and res.connected.sum() == 12


def test_only_loops_between_two_large_parts_get_the_chain_tolerance() -> None:
    from pbrcli.reconstruction.refine import components

    # Parts: 0-11, 12-23 (large), 24-26 (small, under min_bridged_frames = 10).
    labels = components(27, [(i, i + 1) for i in (*range(11), *range(12, 23), 24, 25)])
    loops = [(0, 5), (3, 15), (10, 25), (20, 26)]
    within, across = PoseRefiner(CameraModel.from_fov(160, 120, 70), 0.3, 4.0)._split_loops(labels, loops)
    assert across == [(3, 15)]
    assert within == [(0, 5), (10, 25), (20, 26)]


def test_two_parts_are_joined_only_by_results_spread_over_many_frames_of_each() -> None:
    from pbrcli.reconstruction.refine import _Odometry, components

    def odo(i: int, j: int) -> _Odometry:
        return _Odometry(i, j, np.eye(4), np.eye(6))

    # Parts 0-11, 12-23, 24-35. Parts 1 and 2 are joined at 12 frames of each;
    # parts 1 and 3 by two adjacent view pairs only (as a wrong join was, 0.33 m off).
    labels = components(36, [(i, i + 1) for i in (*range(11), *range(12, 23), *range(24, 35))])
    wide = [odo(i, i + 12) for i in range(12)]
    narrow = [odo(4, 30), odo(5, 31)]
    refiner = PoseRefiner(CameraModel.from_fov(160, 120, 70), 0.3, 4.0)
    assert refiner._supported(labels, wide + narrow) == wide
    assert refiner._supported(labels, wide[:9]) == []  # 9 frames of each: fewer than min_bridged_frames
