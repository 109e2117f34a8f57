"""Benchmark of 3D points tracking: one target update with m = 2000 points, and whole tracker steps.

Prints median and 90th percentile wall-clock times (perf_counter); asserts
nothing about time. The update is timed together with its parts, in the same
run, so that the cost of the Gaussian noise draw (a floor no arithmetic can
remove: 3 m normals) reads side by side with the rest, and numpy's ziggurat
``standard_normal`` (what the update drew before the Box-Muller noise) is
timed beside it. Run with
``make bench`` or ``python tests/benchmarks/bench_points.py``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable

import numpy as np

from pbrcli.config import PointsConfig
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import invert
from pbrcli.perception.particles import (
    box_coordinates,
    gaussian_noise,
    generate_points,
    mixture_weights,
    systematic_copies,
    update_points,
)
from pbrcli.perception.points import CameraView, PointsTracker
from pbrcli.perception.targets import Target, gaussian_kld

M = 2000
REPEATS = 3000
CAM = CameraModel.from_fov(640, 480, 60.0)


def _times(fn: Callable[[], object], repeats: int = REPEATS) -> tuple[float, float]:
    """Median and 90th percentile (microseconds) of ``repeats`` calls after a warm-up."""
    for _ in range(50):
        fn()
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return float(np.median(out) * 1e6), float(np.percentile(out, 90) * 1e6)


def _line(name: str, figures: tuple[float, float]) -> str:
    return f"  {name:<46s} median {figures[0]:8.1f} us   p90 {figures[1]:8.1f} us"


def _scene() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.random.Generator]:
    rng = np.random.default_rng(0)
    T_w_c = np.eye(4)
    box = np.array([280.0, 200.0, 360.0, 280.0])
    points = generate_points(T_w_c, CAM, np.array([250.0, 170.0, 390.0, 310.0]), M, 6.0, 14.0, rng)
    return points, invert(T_w_c), box, rng


def test_target_update_m2000() -> None:
    points, T_c_w, box, rng = _scene()
    cfg = PointsConfig()
    target = Target.from_points(1, points, 0.0, np.eye(4), 1)

    def full_update() -> None:
        # what PointsTracker does on a keyframe: Algorithm 2, then the statistics
        new = update_points(target.points, T_c_w, CAM, box, cfg.noise_std, cfg.w1, cfg.w2, rng)
        assert new is not None
        old_c, old_s = target.set_points(new)
        target.kld = gaussian_kld(target.centre, target.covariance, old_c, old_s)

    noisy = rng.standard_normal((3, M)) * cfg.noise_std + points.T
    d, front = box_coordinates(T_c_w, CAM, noisy, box)
    w = mixture_weights(d.copy(), front, box, cfg.w1, cfg.w2)
    rows = [
        ("one target update, m = 2000 (Alg. 2 + h + KLD)", _times(full_update)),
        ("  Algorithm 2 alone (update_points)",
         _times(lambda: update_points(points, T_c_w, CAM, box, cfg.noise_std, cfg.w1, cfg.w2, rng))),
        ("  noise draw alone: 3 m normals (gaussian_noise)", _times(lambda: gaussian_noise(M, cfg.noise_std, rng))),
        ("    (numpy standard_normal((3, m)), for comparison)", _times(lambda: rng.standard_normal((3, M)))),
        ("  projection to box units", _times(lambda: box_coordinates(T_c_w, CAM, noisy, box))),
        ("  weights f = w1 N + w2 U", _times(lambda: mixture_weights(d.copy(), front, box, cfg.w1, cfg.w2))),
        ("    (the copy of d the line above includes)", _times(lambda: d.copy())),
        ("  systematic resampling (copies + repeat)",
         _times(lambda: np.repeat(noisy, systematic_copies(w, rng), axis=1))),
        ("  statistics (mean, cov, h)", _times(lambda: target.set_points(target.points))),
    ]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    print(f"\n3D points tracking: one target update (m = {M}, {REPEATS} runs, load average {load:.2f}, "
          f"{os.cpu_count()} cpus)")
    for name, figures in rows:
        print(_line(name, figures))


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


class _StepScene:
    """K targets born of K boxes on a 5-wide grid of the first view; one box (the rock's) per step.

    Before each step every target's keyframe is moved away so that the
    associated target updates: the step times association against all K
    targets plus one keyframe update.
    """

    def __init__(self, k_targets: int) -> None:
        # h_c so low that no target converges (a converged target is frozen and would skip the update)
        self.tracker = PointsTracker(dataclasses.replace(PointsConfig(), h_c=-100.0), np.random.default_rng(1))
        self.rock = np.array([0.0, 10.0, 0.0])
        self.views = [_look_at(self.rock + [10 * math.cos(a), 10 * math.sin(a), 8.0], self.rock)
                      for a in np.linspace(0.0, 2 * math.pi, 64, endpoint=False)]
        T0 = self.views[0]
        u0, v0 = self._pixel(T0)
        # box 0 is the rock's (at the image centre); the others sit on a grid to its lower right
        boxes = [[u0 - 25 + 60 * (i % 5), v0 - 25 + 60 * (i // 5), u0 + 25 + 60 * (i % 5), v0 + 25 + 60 * (i // 5)]
                 for i in range(k_targets)]
        self.tracker.step(CameraView(0.0, T0, CAM), np.array(boxes), list(range(k_targets)), True)
        assert len(self.tracker.targets) == k_targets
        self.i = 0

    def _pixel(self, T: np.ndarray) -> tuple[float, float]:
        q = (self.rock - T[:3, 3]) @ T[:3, :3]
        return CAM.fx * q[0] / q[2] + CAM.cx, CAM.fy * q[1] / q[2] + CAM.cy

    def step(self) -> None:
        self.i += 1
        T = self.views[self.i % 3]  # stay near the first view: the first rock's target keeps being associated
        u, v = self._pixel(T)
        for tg in self.tracker.targets.values():
            tg.iterations_since_update = 0
            tg.keyframe_T_w_c = self.views[32]
        self.tracker.step(CameraView(float(self.i), T, CAM), np.array([[u - 25, v - 25, u + 25, v + 25]]), [0], False)


def test_tracker_step_with_targets() -> None:
    """A whole ``PointsTracker.step``: association of one box against K targets and one keyframe update."""
    print("\n3D points tracking: PointsTracker.step, one box, K live targets (m = 2000), one keyframe update")
    for k_targets in (1, 5, 20):
        scene = _StepScene(k_targets)
        figures = _times(scene.step, 500)
        updates = max(tg.n_updates for tg in scene.tracker.targets.values())
        print(_line(f"step with K = {k_targets}", figures) + f"   ({updates} updates of the associated target)")


if __name__ == "__main__":
    test_target_update_m2000()
    test_tracker_step_with_targets()
