"""Reconstruction quality on the simulator's world (granite_dells), with its pose-error model.

The mapping pass is three circles around the PBR at 3 frames/s (the
scenario's mapping rate at 1 m/s); the logged camera poses carry the
simulator's default error (an Ornstein-Uhlenbeck walk of 0.3 m std, 30 s
correlation, 2 cm white jitter, vertical half; yaw walk of 0.5 deg). The
figures are printed (docs/reconstruction.md quotes them) and the aims asserted.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from pbrcli.config import Config
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import transform_points
from pbrcli.io.clouds import Cloud
from pbrcli.reconstruction.clean import BCylinder, CloudCleaner
from pbrcli.reconstruction.quality import Quality, align_to_mesh, measure
from pbrcli.reconstruction.refine import PoseRefiner
from pbrcli.reconstruction.rgbd import TsdfIntegrator
from pbrcli.reconstruction.synthetic import circle_poses

pytestmark = pytest.mark.slow

RATE_HZ = 3.0


def _world() -> tuple[Any, Any]:
    sim = pytest.importorskip("pbrcli.sim.world")
    from pbrcli.sim.scenario import load_scenario

    world = sim.build_world(load_scenario("granite_dells"))
    return world, world.pbrs[0]


def _logged(truth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    from pbrcli.sim.survey import pose_errors

    n = len(truth)
    # Use the simulator's own error model; start the walk well into the flight (not at 0).
    burn = int(120 * RATE_HZ)
    err = pose_errors(n + burn, 1 / RATE_HZ, 0.3, 30.0, 0.02, rng)[burn:]
    yaw = np.radians(0.5) * pose_errors(n + burn, 1 / RATE_HZ, 1.0, 30.0, 0.1, rng)[burn:, 0]
    out = truth.copy()
    Rz = Rotation.from_euler("z", yaw[:, None]).as_matrix()
    out[:, :3, :3] = Rz @ truth[:, :3, :3]
    out[:, :3, 3] += err
    return out


def _mesh(world: Any, pbr: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    parts = [world.terrain, pbr.pedestal, pbr.rock]
    v, t, rock = [], [], []
    n = 0
    for k, m in enumerate(parts):
        v.append(m.vertices)
        t.append(m.triangles + n)
        rock.append(np.full(len(m.triangles), k == 2))
        n += len(m.vertices)
    return np.concatenate(v), np.concatenate(t), np.concatenate(rock)


def _reconstruct(cam: CameraModel, frames: list[Any], poses: np.ndarray, cyl: BCylinder, cfg: Config) -> Cloud:
    rc = cfg.reconstruction
    tsdf = TsdfIntegrator(cam, rc.voxel_size, rc.sdf_trunc_voxels, rc.depth_min, rc.depth_max)
    for f, T in zip(frames, poses, strict=True):
        tsdf.step(f.rgb, f.depth, T)
    return CloudCleaner(rc.crop_margin, rc.outlier_neighbours, rc.outlier_std_ratio, rc.compact_voxel).step(
        tsdf.extract(), cyl).dense


def _fmt(q: Quality) -> str:
    return (f"accuracy {1000 * q.accuracy:.1f} mm, completeness {100 * q.completeness:.1f} %, "
            f"base band {100 * q.base_completeness:.1f} %")


def test_quality_on_the_simulated_pbr() -> None:
    from pbrcli.sim.render import RgbdRenderer

    world, pbr = _world()
    cfg = Config()
    cam = CameraModel.from_fov(320, 240, 60.0)
    rock_v = pbr.rock.vertices
    cx, cy = pbr.position
    r_e = float(np.max(np.hypot(np.r_[rock_v[:, 0], pbr.pedestal.vertices[:, 0]] - cx,
                                np.r_[rock_v[:, 1], pbr.pedestal.vertices[:, 1]] - cy)))
    z_lo, z_hi = float(pbr.pedestal.vertices[:, 2].min()), float(rock_v[:, 2].max())
    cyl = BCylinder((cx, cy), z_lo, z_hi, r_e)
    radius = r_e + cfg.motion.r_m
    per_circle = int(round(2 * np.pi * radius / cfg.motion.v_max * RATE_HZ))
    heights = (z_lo + 0.6, 0.5 * (z_lo + z_hi) + 1.0, z_hi + 1.2)
    truth = circle_poses(np.array([cx, cy]), radius, heights, per_circle, 0.5 * (z_lo + z_hi))
    renderer = RgbdRenderer(world.objects, cam, 0.3, 10.0, 0.001)
    rng = np.random.default_rng(7)
    frames = [renderer.step(T, rng) for T in truth]
    logged = _logged(truth, np.random.default_rng(11))
    refined = PoseRefiner(cam, cfg.reconstruction.depth_min, cfg.reconstruction.depth_max).step(
        [f.rgb for f in frames], [f.depth for f in frames], logged)
    v, t, rock = _mesh(world, pbr)
    region = (np.array([cx, cy]), r_e + cfg.reconstruction.crop_margin)
    results = {}
    # As pbrmap reconstruct does, the refined pass fuses only the frames odometry ties together.
    keep = np.flatnonzero(refined.connected) if refined.connected is not None else np.arange(len(frames))
    passes = (("true poses", frames, truth), ("logged", frames, logged),
              ("refined", [frames[k] for k in keep], refined.T_w_c[keep]))
    for name, used, poses in passes:
        cloud = _reconstruct(cam, used, poses, cyl, cfg)
        geo = measure(cloud.points, v, t, rock, pbr.contact_z, np.random.default_rng(1), region=region)
        T = align_to_mesh(cloud.points, v, t, np.random.default_rng(2), region=region)
        shape = measure(transform_points(T, cloud.points), v, t, rock, pbr.contact_z, np.random.default_rng(1),
                        region=region)
        results[name] = (geo, shape)
        print(f"\n{name}: {len(cloud)} points; georeferenced: {_fmt(geo)}; after a rigid fit: {_fmt(shape)}"
              f" (fit moved {np.linalg.norm(T[:3, 3]):.3f} m)")
    print(f"frames {len(truth)} ({len(keep)} fused after refinement); pose corrections: {refined.summary()}")
    geo_ref, shape_ref = results["refined"]
    _, shape_log = results["logged"]
    assert shape_ref.accuracy < 0.01
    assert shape_ref.completeness > shape_log.completeness
    assert shape_ref.completeness > 0.9
