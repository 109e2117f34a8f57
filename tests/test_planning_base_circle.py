"""The base circle of the mapping plan and its gimbal schedule (a departure from the paper: docs/planning.md)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pbrcli.config import MotionConfig
from pbrcli.planning.bcylinder import BCylinder
from pbrcli.planning.coverage import seen_by_views, side_grid
from pbrcli.planning.mapping import base_circle_z, mapping_circles
from pbrcli.planning.plans import plan_mapping

CYL = BCylinder((5.0, -3.0), 0.0, 3.0, 1.2)
HFOV, VFOV = math.radians(60), math.radians(46.8)
UAV = [18.5, -3.0, 15.0]


def test_base_circle_off_is_the_authors_plan() -> None:
    cfg = dataclasses.replace(MotionConfig(), base_circle=False)
    plan = plan_mapping(CYL, UAV, cfg, HFOV, VFOV, ground_z=0.0)
    circles = mapping_circles(CYL, cfg, VFOV, 0.0)
    assert plan.n_circles == len(circles)
    # start, the circles' way points, the closing point: the circles exactly as the heights rule puts them
    assert np.allclose(plan.keypoints[1:-1, :3], np.vstack(circles)[:, :3])
    assert plan.gimbal is not None and np.allclose(plan.gimbal, math.radians(45.0))


def test_base_circle_first_with_the_gimbal_up() -> None:
    cfg = MotionConfig()
    plan = plan_mapping(CYL, UAV, cfg, HFOV, VFOV, start_depression=math.radians(60), ground_z=0.0)
    authors = mapping_circles(CYL, cfg, VFOV, 0.0)
    w = cfg.waypoints_per_circle
    assert plan.n_circles == len(authors) + 1
    base = plan.keypoints[1:1 + w]
    assert np.allclose(base[:, 2], CYL.z_min + cfg.base_circle_height)
    assert np.allclose(np.hypot(base[:, 0] - 5.0, base[:, 1] + 3.0), CYL.radius + cfg.r_m)
    # the authors' circles follow at their own heights
    assert np.allclose(plan.keypoints[1 + w:-1, 2], np.vstack(authors)[:, 2])
    assert plan.gimbal is not None
    assert np.degrees(plan.gimbal[0]) == pytest.approx(60.0)
    assert np.degrees(plan.gimbal[1:1 + w]) == pytest.approx(15.0)
    assert np.degrees(plan.gimbal[1 + w:]) == pytest.approx(45.0)
    # the schedule in time: 60 deg at the start, turning during the approach, 15 on the base circle, 45 at the end
    times = plan.keypoint_times()
    assert np.all(np.diff(times) >= 0) and times[-1] == pytest.approx(plan.duration)
    dep = plan.depression_at(np.array([0.0, times[1], 0.5 * (times[2] + times[3]), plan.duration]))
    assert dep is not None
    assert np.degrees(dep) == pytest.approx([60.0, 15.0, 15.0, 45.0])
    pos = plan.trajectory.sample(np.array([0.5 * (times[2] + times[3])]))[0]
    assert pos[0, 2] == pytest.approx(CYL.z_min + cfg.base_circle_height, abs=0.05)


def test_ground_clearance_raises_the_base_circle() -> None:
    cfg = MotionConfig()
    assert base_circle_z(CYL, cfg) == pytest.approx(1.0)
    assert base_circle_z(CYL, cfg, ground_z=0.5) == pytest.approx(0.5 + cfg.base_clearance)
    assert base_circle_z(CYL, cfg, ground_z=-3.0) == pytest.approx(1.0)
    # a base circle that would not be below the authors' first circle is left out
    high = dataclasses.replace(cfg, base_circle_height=10.0)
    n_authors = len(mapping_circles(CYL, cfg, VFOV))
    assert plan_mapping(CYL, UAV, high, HFOV, VFOV, ground_z=0.0).n_circles == n_authors
    # high ground under the circle lifts it (1.2 + 0.8 m)
    plan = plan_mapping(CYL, UAV, cfg, HFOV, VFOV, ground_z=1.2)
    assert plan.n_circles == n_authors + 1 and plan.keypoints[1, 2] == pytest.approx(2.0)


def test_no_base_circle_without_a_known_ground() -> None:
    """An estimated b-cylinder's bottom can be a metre under the ground: no low circle without a ground height."""
    cfg = MotionConfig()
    plan = plan_mapping(CYL, UAV, cfg, HFOV, VFOV)
    assert plan.n_circles == len(mapping_circles(CYL, cfg, VFOV))
    assert plan.gimbal is not None and np.allclose(plan.gimbal, math.radians(45.0))
    assert plan.keypoints[1:, 2].min() > CYL.z_min + 2.0


def test_coverage_takes_each_views_own_depression() -> None:
    pts, nrm = side_grid(CYL, 0.0, 3.0, 36, 0.1)
    rng = np.random.default_rng(3)
    az = rng.uniform(0, 2 * np.pi, 40)
    views = np.column_stack([5.0 + 2.7 * np.cos(az), -3.0 + 2.7 * np.sin(az), rng.uniform(0.5, 6, 40), az + np.pi])
    dep = rng.uniform(-0.2, 1.2, 40)
    both = seen_by_views(pts, nrm, views, dep, math.radians(40), HFOV)
    one_by_one = np.zeros(len(pts), bool)
    for v, d in zip(views, dep, strict=True):
        one_by_one |= seen_by_views(pts, nrm, v[None], float(d), math.radians(40), HFOV)
    assert np.array_equal(both, one_by_one) and 0 < both.mean() < 1
