"""Regression tests of bugs found running the chain end to end on the simulator's surveys."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pbrcli.geometry.camera import CameraModel
from pbrcli.reconstruction.rgbd import TsdfIntegrator
from pbrcli.reconstruction.synthetic import Renderer, circle_poses, make_scene


def test_a_frame_with_a_few_valid_pixels_between_open3d_samples_integrates_nothing() -> None:
    """blender_field: a mapping frame left with a handful of depth pixels inside the b-cylinder.

    Open3D raised "No block is touched in TSDF volume" and `pbrmap reconstruct`
    ended with an internal error; such a frame now counts as integrating nothing
    and the frames after it fuse as before.
    """
    cam = CameraModel.from_fov(160, 120, 70)
    scene = make_scene(np.random.default_rng(0))
    poses = circle_poses(np.zeros(2), 2.1, (1.2, 2.0), 12, 0.3)
    renderer = Renderer(scene, cam)
    frames = [renderer.render(T) for T in poses]
    tsdf = TsdfIntegrator(cam, 0.02, 4.0, 0.3, 4.0)
    sparse = np.zeros((120, 160), np.float32)
    sparse[1, 1] = 2.0  # one valid pixel, off Open3D's sampling stride
    assert tsdf.step(frames[0][0], sparse, poses[0]) == 0
    assert tsdf.frames == 0 and len(tsdf.extract()) == 0
    for (c, d), T in zip(frames, poses, strict=True):
        assert tsdf.step(c, d, T) > 0
    assert tsdf.frames == len(frames) and len(tsdf.extract()) > 10000


def _simulated_pbr(index: int) -> tuple[Any, dict[str, Any], np.ndarray, np.ndarray]:
    """PBR ``index`` of test_analysis_sim's world: the model, its truth, a clean cloud of it, its axis."""
    from test_analysis_sim import SCENARIO, pbr_cloud

    from pbrcli.sim.scenario import parse_scenario
    from pbrcli.sim.truth import pbr_truth
    from pbrcli.sim.world import build_world

    w = build_world(parse_scenario(SCENARIO, Path("fragility_test.toml")))
    pbr = w.pbrs[index]
    truth = pbr_truth(pbr, w)
    return pbr, truth, pbr_cloud(pbr, w, np.random.default_rng(index)), np.array(truth["b_cylinder"]["centre"][:2])


def test_a_contact_seen_on_one_flank_only_gives_no_alpha() -> None:
    """granite_dells with contact_fraction 0.7: the report gave alpha 0.0 deg (truth 36.5 deg).

    Only one flank of the broad contact was reconstructed, so the centre of
    mass's plumb point fell outside the seen contact and alpha came out 0 (a
    rock that would topple). A standing rock's plumb point is inside its
    contact: the analysis now says the contact was seen only in part.
    """
    from pbrcli.analysis.fragility import FragilityAnalyzer

    pbr, truth, cloud, axis = _simulated_pbr(0)
    analyser = FragilityAnalyzer(surface="convex_hull")
    full = analyser.step(cloud, np.random.default_rng(0), axis)
    assert full.ok and full.plumb_inside  # the whole contact seen: alpha as the truth's
    # Hide the rock's lowest 10 cm except on the flank beyond x0 (east of the contact's middle).
    x0 = float(np.quantile(pbr.contact_xy[:, 0], 0.8))
    near = (cloud[:, 2] > pbr.contact_z + 1e-4) & (cloud[:, 2] < pbr.contact_z + 0.10)
    rock_xy = np.hypot(*(cloud[:, :2] - pbr.contact_xy.mean(axis=0)).T) < 1.0
    one_flank = cloud[~(near & rock_xy & (cloud[:, 0] < x0))]
    part = analyser.step(one_flank, np.random.default_rng(0), axis)
    assert part.status == "partial_contact", (part.status, part.alpha_deg, part.reason)
    assert part.alpha is None and part.volume is None
    assert "reconstructed only in part" in part.reason


def test_a_contact_seen_on_too_small_an_arc_gives_no_alpha() -> None:
    """A closed-loop reconstruction (blender_field seed 0, no base circle) saw the flank near the
    seat on 12 to 27 of 48 bearings, 146 to 172 deg unseen round the plumb point, and the hull
    chord across the gap gave alphas of 0.7 to 3.6 deg for truths of 10 to 11: made up. A contact
    seen on less than 270 deg of its plumb point is now reported as seen in part."""
    from pbrcli.analysis.fragility import FragilityAnalyzer, unseen_arc_deg

    ring = np.column_stack([np.cos(np.radians(np.arange(0, 360, 7.5))), np.sin(np.radians(np.arange(0, 360, 7.5)))])
    assert unseen_arc_deg(ring, np.zeros(2)) == pytest.approx(7.5)
    assert unseen_arc_deg(ring[ring[:, 1] >= -1e-9], np.zeros(2)) == pytest.approx(180.0)
    assert unseen_arc_deg(np.zeros((0, 2)), np.zeros(2)) == 360.0

    pbr, truth, cloud, axis = _simulated_pbr(1)
    analyser = FragilityAnalyzer(surface="convex_hull")
    assert analyser.step(cloud, np.random.default_rng(0), axis).ok
    # Hide the rock's lowest 10 cm on a 150 deg sector (bearings 105 to 255 deg from the contact's middle).
    c = pbr.contact_xy.mean(axis=0)
    bearing = np.degrees(np.arctan2(cloud[:, 1] - c[1], cloud[:, 0] - c[0])) % 360.0
    near = (cloud[:, 2] > pbr.contact_z + 1e-4) & (cloud[:, 2] < pbr.contact_z + 0.10)
    rock_xy = np.hypot(*(cloud[:, :2] - c).T) < 1.0
    part = analyser.step(cloud[~(near & rock_xy & (bearing > 105) & (bearing < 255))], np.random.default_rng(0), axis)
    assert part.status == "partial_contact", (part.status, part.alpha_deg, part.reason)
    assert part.alpha is None and "unseen" in part.reason
    # Allowing any arc, the same cloud gives the chord's alpha, well below the truth.
    chord = FragilityAnalyzer(surface="convex_hull", max_unseen_deg=360.0).step(
        cloud[~(near & rock_xy & (bearing > 105) & (bearing < 255))], np.random.default_rng(0), axis)
    assert chord.ok and chord.alpha_deg is not None and chord.alpha_deg < truth["alpha_deg"] - 1.0
