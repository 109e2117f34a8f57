"""Reconstruction benchmarks (run with ``make bench``; they print, never assert timings).

- TSDF integration at 640x480 with 1 cm voxels: pbrmap's :class:`TsdfIntegrator`
  against a bare Open3D VoxelBlockGrid loop on the same frames, in the same run
  (same process, alternating, best of three), and the overhead ratio;
- pose refinement time for the same pass;
- SfM (pycolmap, CPU) time for a mapping pass;
- peak resident memory of each, measured in a fresh process (``ru_maxrss``).
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import time
from typing import Any

import numpy as np

from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import invert

N_FRAMES = 30


def _frames(width: int, height: int, n: int) -> tuple[CameraModel, np.ndarray, list[Any]]:
    from pbrcli.reconstruction.synthetic import Renderer, circle_poses, make_scene

    scene = make_scene(np.random.default_rng(0))
    cam = CameraModel.from_fov(width, height, 70)
    poses = circle_poses(np.zeros(2), 2.1, (1.2, 2.0), n // 2, 0.3)
    r = Renderer(scene, cam)
    return cam, poses, [r.render(T) for T in poses]


def _pbrmap_loop(cam: CameraModel, poses: np.ndarray, frames: list[Any]) -> tuple[float, int]:
    from pbrcli.reconstruction.rgbd import TsdfIntegrator

    t = time.perf_counter()
    tsdf = TsdfIntegrator(cam, 0.01, 4.0, 0.3, 4.0)
    for (c, d), T in zip(frames, poses, strict=True):
        tsdf.step(c, d, T)
    dt = time.perf_counter() - t
    return dt, len(tsdf.extract())


def _bare_loop(cam: CameraModel, poses: np.ndarray, frames: list[Any]) -> tuple[float, int]:
    """The minimum an Open3D user writes: depth range applied, tensors in, integrate, nothing else.

    The depth range is applied to the image as pbrmap does: Open3D's block
    allocation does not skip depth beyond ``depth_max`` by itself (measured:
    without the clip the bare loop ran at 11.5 against pbrmap's 18.5
    frames/s, same extracted points), which would flatter pbrmap.
    """
    import open3d as o3d
    import open3d.core as o3c

    K = cam.K.copy()
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    Kt = o3c.Tensor(K)
    t = time.perf_counter()
    vbg = o3d.t.geometry.VoxelBlockGrid(("tsdf", "weight", "color"), (o3c.float32, o3c.float32, o3c.float32),
                                        ((1), (1), (3)), 0.01, 16, 20000, o3c.Device("CPU:0"))
    for (c, d), T in zip(frames, poses, strict=True):
        dm = np.where((d >= 0.3) & (d <= 4.0), d, np.float32(0.0)).astype(np.float32)
        depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(dm)))
        color = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(c, dtype=np.float32) / 255.0))
        E = o3c.Tensor(invert(T))
        blocks = vbg.compute_unique_block_coordinates(depth, Kt, E, 1.0, 4.0, 4.0)
        vbg.integrate(blocks, depth, color, Kt, Kt, E, 1.0, 4.0, 4.0)
    dt = time.perf_counter() - t
    return dt, int(vbg.extract_point_cloud(1.5).point.positions.shape[0])


def _child(task: str) -> dict[str, float]:
    out: dict[str, float] = {}
    if task == "integrate":
        cam, poses, frames = _frames(640, 480, N_FRAMES)
        best_p, best_b = np.inf, np.inf
        for _ in range(3):  # alternate so that load from other processes hits both alike
            dp, n_p = _pbrmap_loop(cam, poses, frames)
            db, n_b = _bare_loop(cam, poses, frames)
            best_p, best_b = min(best_p, dp), min(best_b, db)
        out.update(pbrmap_fps=N_FRAMES / best_p, bare_fps=N_FRAMES / best_b, points_pbrmap=n_p, points_bare=n_b)
    elif task == "refine":
        from pbrcli.reconstruction.refine import PoseRefiner
        from pbrcli.reconstruction.synthetic import perturb, smooth_pose_error

        cam, poses, frames = _frames(640, 480, N_FRAMES)
        logged = perturb(poses, smooth_pose_error(len(poses), np.random.default_rng(1), 0.2, 0.5))
        t = time.perf_counter()
        res = PoseRefiner(cam, 0.3, 4.0).step([f[0] for f in frames], [f[1] for f in frames], logged)
        out.update(refine_s=time.perf_counter() - t, edges=res.n_edges)
    elif task == "sfm":
        from pbrcli.config import Config
        from pbrcli.reconstruction.sfm import reconstruct_sfm

        cam, poses, frames = _frames(640, 480, N_FRAMES)
        report: dict[str, Any] = {"timings_s": {}}
        t = time.perf_counter()
        cloud = reconstruct_sfm([f[0] for f in frames], poses, cam, Config(), lambda *a: None, report)
        out.update(sfm_s=time.perf_counter() - t, sfm_points=len(cloud),
                   features_and_matching_s=report["timings_s"]["features_and_matching"])
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def _run(task: str) -> dict[str, float]:
    pool = mp.get_context("spawn").Pool(1)
    try:
        return pool.apply(_child, (task,))
    finally:
        # close + join, not the context manager's terminate: pycolmap's failure handler
        # prints a stack trace when its process is sent SIGTERM.
        pool.close()
        pool.join()


def test_integration_fps_vs_bare_open3d() -> None:
    r = _run("integrate")
    overhead = r["bare_fps"] / r["pbrmap_fps"] - 1.0
    print(f"\nTSDF 640x480, 1 cm voxels, {N_FRAMES} frames (best of 3, alternating):"
          f" pbrmap {r['pbrmap_fps']:.1f} frames/s, bare Open3D {r['bare_fps']:.1f} frames/s,"
          f" overhead {100 * overhead:+.1f} %; points {r['points_pbrmap']:.0f} vs {r['points_bare']:.0f};"
          f" peak RSS {r['peak_rss_mb']:.0f} MB")


def test_pose_refinement_time() -> None:
    r = _run("refine")
    print(f"\npose refinement 640x480 (odometry at 320x240), {N_FRAMES} frames: {r['refine_s']:.1f} s,"
          f" {r['edges']:.0f} edges; peak RSS {r['peak_rss_mb']:.0f} MB")


def test_sfm_time_for_a_mapping_pass() -> None:
    r = _run("sfm")
    print(f"\nSfM (pycolmap CPU) 640x480, {N_FRAMES} frames: {r['sfm_s']:.1f} s"
          f" (features + matching {r['features_and_matching_s']:.1f} s), {r['sfm_points']:.0f} points;"
          f" peak RSS {r['peak_rss_mb']:.0f} MB")
