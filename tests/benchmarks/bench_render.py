"""Benchmark of the simulator: RGB-D frames per second at 640 x 480, the detector model's label
cost, and the seven-PBR scripted survey (blender_field) end to end.

Prints wall-clock (perf_counter) and CPU (process_time) figures; asserts
nothing about time. Side by side in the same run: a full label image at
the detector's stride against the labels cast only inside the objects'
projected bounding boxes (what the survey uses). The survey benchmark runs
only with PBRMAP_BENCH_SURVEY=1 (it takes minutes): ``PBRMAP_BENCH_SURVEY=1
make bench``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from pbrcli.config import Config
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import make_transform
from pbrcli.sim.render import RgbdRenderer
from pbrcli.sim.scenario import load_scenario
from pbrcli.sim.survey import simulate, yaw_quaternions
from pbrcli.sim.world import build_world


def _views(n: int, seed: int) -> list[np.ndarray]:
    """Camera poses over the blender field: half at survey altitude, half close to a PBR (mapping)."""
    cfg = Config()
    T_b_c = make_transform(cfg.camera.extrinsic_translation, cfg.camera.extrinsic_quaternion)
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        if i % 2:
            p = np.array([rng.uniform(-25, 25), rng.uniform(-18, 18), 15.0])
            yaw = rng.uniform(-np.pi, np.pi)
        else:
            a = rng.uniform(-np.pi, np.pi)
            p = np.array([-3.0 + 2.8 * np.cos(a), -4.0 + 2.8 * np.sin(a), 4.0])
            yaw = a + np.pi
        out.append(make_transform(p, yaw_quaternions(np.array([yaw]))[0]) @ T_b_c)
    return out


def _time(fn, views):  # type: ignore[no-untyped-def]
    fn(views[0])  # warm-up (builds Embree's scene)
    t0, c0 = time.perf_counter(), time.process_time()
    for v in views:
        fn(v)
    return (time.perf_counter() - t0) / len(views), (time.process_time() - c0) / len(views)


def test_render_frames_per_second() -> None:
    world = build_world(load_scenario("blender_field"))
    cam = CameraModel.from_fov(640, 480, 60.0)
    r = RgbdRenderer(world.objects, cam)
    views = _views(40, 0)
    rng = np.random.default_rng(0)
    wall, cpu = _time(lambda T: r.step(T, rng), views)
    tris = sum(len(o.mesh.triangles) for o in world.objects)
    print(f"\nrender 640x480 RGB-D+labels ({tris} triangles): {1 / wall:.1f} frames/s wall, "
          f"{1 / cpu:.1f} frames/s per CPU second ({os.cpu_count()} cores, load {os.getloadavg()[0]:.1f})")
    full_wall, full_cpu = _time(lambda T: r.labels(T, 2), views)
    box_wall, box_cpu = _time(lambda T: r.object_hits(T, 2), views)
    print(f"detector labels, stride 2: full image {1000 * full_wall:.2f} ms ({1000 * full_cpu:.2f} ms CPU), "
          f"object boxes only {1000 * box_wall:.2f} ms ({1000 * box_cpu:.2f} ms CPU): "
          f"{full_wall / box_wall:.1f}x faster")


@pytest.mark.skipif(os.environ.get("PBRMAP_BENCH_SURVEY") != "1", reason="set PBRMAP_BENCH_SURVEY=1 (minutes)")
def test_seven_pbr_survey_time(tmp_path: Path) -> None:
    sc = load_scenario("blender_field")
    t0, c0 = time.perf_counter(), time.process_time()
    res = simulate(sc, Config(), tmp_path / "blender_field.bag")
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    size = (tmp_path / "blender_field.bag").stat().st_size / 1e6
    print(f"\nblender_field survey: {res.duration:.0f} s of flight, {res.counts['frames']} RGB-D frames, "
          f"{res.counts['detections']} detection messages, {size:.0f} MB: {wall:.0f} s wall, {cpu:.0f} s CPU "
          f"(load {os.getloadavg()[0]:.1f}); detector precision {res.precision:.3f} recall {res.recall:.3f}")
