"""Benchmark of planning: a mapping plan with its trajectory, an estimation plan, a 1 km^2 survey.

Prints median and 90th percentile wall-clock times (perf_counter) after a
warm-up, and asserts nothing about time. Side by side in the same run: the
planned trajectory (a stop where the approach meets the circles, and
time-balancing re-solves) with its cost (the
planning time they cost and the flight time they save), against one
unbalanced snap curve through every key point; for the survey, the
straight-line lawn-mower (pbrcli/planning/survey_path.py) against one snap
curve through its densified key points, the survey path before. Run with
``make bench`` or ``python tests/benchmarks/bench_planning.py``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable

import numpy as np

from pbrcli.config import MotionConfig
from pbrcli.geometry.camera import CameraModel
from pbrcli.planning.bcylinder import BCylinder
from pbrcli.planning.lawnmower import footprint_spacing, lawnmower, lawnmower_yaw
from pbrcli.planning.minsnap import min_snap_trajectory
from pbrcli.planning.plans import approach_then, densify, plan_estimation, plan_mapping, plan_survey

CFG = MotionConfig()
CAM = CameraModel.from_fov(640, 480, 60.0)
HFOV = math.radians(60.0)
CYL = BCylinder((0.0, 0.0), 0.0, 2.0, 1.0)  # a 2 m tall PBR of radius 1 m
UAV = np.array([13.0, 0.0, 15.0])
KM2 = [[0.0, 0.0], [1000.0, 0.0], [1000.0, 1000.0], [0.0, 1000.0]]


def _times(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median and 90th percentile (ms) of ``repeats`` calls after a warm-up."""
    fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    a = np.array(out) * 1e3
    return float(np.median(a)), float(np.percentile(a, 90))


def _row(what: str, med: float, p90: float) -> None:
    print(f"  {what:<62} median {med:9.2f} ms   p90 {p90:9.2f} ms")


def test_mapping_and_estimation_plans() -> None:
    print(f"\nplanning (load average {os.getloadavg()[0]:.1f})")
    plan = plan_mapping(CYL, UAV, CFG, HFOV)
    kp = plan.keypoints
    yr = math.radians(CFG.yaw_rate_max_deg)
    _row(f"mapping plan: circles + trajectory + coverage ({len(kp)} key points)",
         *_times(lambda: plan_mapping(CYL, UAV, CFG, HFOV), 30))
    _row("  of which the trajectory (approach, stop, circles; balanced)",
         *_times(lambda: approach_then(kp, CFG), 30))
    _row("  one snap curve through all key points, unbalanced (one solve)",
         *_times(lambda: min_snap_trajectory(kp, CFG.v_max, CFG.a_max, 9, yr, refine=0), 30))
    est = plan_estimation([0.0, 0.0, 1.0], UAV, CFG)
    _row(f"estimation plan: circle + trajectory ({len(est.keypoints)} key points)",
         *_times(lambda: plan_estimation([0.0, 0.0, 1.0], UAV, CFG), 30))
    plain = min_snap_trajectory(kp, CFG.v_max, CFG.a_max, 9, yr, refine=0)
    ekp = est.keypoints
    eplain = min_snap_trajectory(ekp, CFG.v_max, CFG.a_max, 9, yr, refine=0)
    print(f"  flight time, mapping:    planned {plan.duration:7.1f} s, one unbalanced curve {plain.duration:7.1f} s "
          f"(ratio {plain.duration / plan.duration:.2f})")
    print(f"  flight time, estimation: planned {est.duration:7.1f} s, one unbalanced curve {eplain.duration:7.1f} s "
          f"(ratio {eplain.duration / est.duration:.2f})")
    print(f"  mapping coverage: side {plan.coverage.side if plan.coverage else float('nan'):.3f}, "
          f"base {plan.coverage.base if plan.coverage else float('nan'):.3f}; "
          f"peaks {plan.trajectory.max_speed:.3f} m/s, {plan.trajectory.max_acceleration:.3f} m/s^2")


def test_survey_one_square_kilometre() -> None:
    spacing = footprint_spacing(CAM, CFG.search_altitude, math.radians(60.0), CFG.side_overlap)
    path = lawnmower_yaw(lawnmower(KM2, CFG.search_altitude, spacing))
    kp = densify(path, 4 * spacing)
    print(f"\nsurvey of 1 km^2 at {CFG.search_altitude:g} m, spacing {spacing:.2f} m: "
          f"{len(path) // 2} lines, {len(kp)} key points (load average {os.getloadavg()[0]:.1f})")
    _row("lawn-mower key points alone", *_times(lambda: lawnmower(KM2, CFG.search_altitude, spacing), 20))
    _row("whole survey plan (straight lines, turns in place)",
         *_times(lambda: plan_survey(KM2, CFG.search_altitude, CFG, CAM, math.radians(60.0)), 3))
    yr = math.radians(CFG.yaw_rate_max_deg)
    _row("  one snap curve through the key points (the former survey path)",
         *_times(lambda: min_snap_trajectory(kp, CFG.v_max, CFG.a_max, 9, yr, refine=0), 3))
    sv = plan_survey(KM2, CFG.search_altitude, CFG, CAM, math.radians(60.0))
    plain = min_snap_trajectory(kp, CFG.v_max, CFG.a_max, 9, yr, refine=0)
    print(f"  flight time: straight lines {sv.duration / 3600:.2f} h, one snap curve {plain.duration / 3600:.2f} h "
          f"(ratio {plain.duration / sv.duration:.2f}); path length "
          f"{np.sum(np.linalg.norm(np.diff(kp[:, :3], axis=0), axis=1)) / 1000:.1f} km")


if __name__ == "__main__":
    test_mapping_and_estimation_plans()
    test_survey_one_square_kilometre()
