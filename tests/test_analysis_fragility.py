"""Fragility analysis on synthetic solids with known answers (clean clouds, 1.2 cm spacing)."""

from __future__ import annotations

import numpy as np
import pytest
from analysis_shapes import (
    box,
    cone,
    cylinder,
    exact_alpha,
    exact_mass_properties,
    sample_cloud,
    tilted_box,
)

from pbrcli.analysis.fragility import (
    LABEL_CONTACT,
    LABEL_GROUND,
    FragilityAnalyzer,
    FragilityResult,
)
from pbrcli.analysis.segmentation import Segmenter
from pbrcli.analysis.tipping import G

SHAPES = {
    # name: (vertices, alpha tolerance in degrees)
    "box": (box(0.5, 0.5, 1.5), 0.5),
    "cylinder": (cylinder(0.3, 1.0), 0.5),
    "cone": (cone(0.4, 1.2), 0.5),
    "tilted_box": (tilted_box(0.6, 0.4, 1.2, 15.0, 0.1), 0.5),
}


def analyse(vertices: np.ndarray, surface: str = "convex_hull", seed: int = 1,
            offset: np.ndarray | None = None, **kw: float) -> FragilityResult:
    cloud = sample_cloud(vertices, np.random.default_rng(seed), offset=offset)
    return FragilityAnalyzer(surface=surface, **kw).step(cloud, np.random.default_rng(0))  # type: ignore[arg-type]


@pytest.mark.parametrize("name", list(SHAPES))
def test_alpha_volume_and_centre_of_mass_of_known_shapes(name: str) -> None:
    vertices, tol_deg = SHAPES[name]
    r = analyse(vertices)
    assert r.ok, r.reason
    assert r.alpha_deg == pytest.approx(np.degrees(exact_alpha(vertices)), abs=tol_deg)
    volume, com = exact_mass_properties(vertices)
    assert r.volume == pytest.approx(volume, rel=0.02)
    assert r.centre_of_mass is not None
    np.testing.assert_allclose(r.centre_of_mass, com, atol=0.006)
    assert r.mass == pytest.approx(r.volume * 2700.0)
    assert r.toppling_acceleration == pytest.approx(G * np.tan(r.alpha))


def test_box_is_18_43_degrees_and_three_times_taller_than_wide() -> None:
    r = analyse(box(0.5, 0.5, 1.5))
    assert r.alpha_deg == pytest.approx(18.43, abs=0.5)
    assert r.com_height == pytest.approx(0.75, abs=0.005)
    assert r.height_to_width == pytest.approx(3.0, abs=0.05)
    assert r.contact_area == pytest.approx(0.25, rel=0.03)
    assert r.plumb_inside
    # The error bar exists and brackets a sane range for a flat-bottomed box.
    assert r.alpha_half_tolerance is not None and r.alpha_double_tolerance is not None
    assert abs(np.degrees(r.alpha_double_tolerance) - 18.43) < 1.0


def test_poisson_surface_matches_the_box() -> None:
    r = analyse(box(0.5, 0.5, 1.5), surface="poisson")
    assert r.surface_method in ("poisson", "convex_hull")
    assert r.volume == pytest.approx(0.375, rel=0.03)
    assert r.alpha_deg == pytest.approx(18.43, abs=0.5)


def test_result_does_not_depend_on_where_the_rock_is() -> None:
    here = analyse(box(0.5, 0.5, 1.5))
    there = analyse(box(0.5, 0.5, 1.5), offset=np.array([120.0, -40.0, 7.5]))
    assert there.alpha == pytest.approx(here.alpha, abs=1e-6)
    assert there.com_height == pytest.approx(here.com_height, abs=1e-6)


def test_tilted_box_tips_towards_its_lean() -> None:
    r = analyse(tilted_box(0.6, 0.4, 1.2, 15.0, 0.1))
    assert r.direction is not None
    # Tilted about +y with positive angle: the top moves to +x, the rock tips towards +x.
    assert np.cos(r.direction) > 0.99


def test_labels_mark_ground_and_contact() -> None:
    r = analyse(cylinder(0.3, 1.0))
    g = r.points[r.labels == LABEL_GROUND]
    c = r.points[r.labels == LABEL_CONTACT]
    assert np.abs(g[:, 2]).max() <= 0.015 + 1e-9
    assert len(c) > 20 and c[:, 2].max() <= 0.031
    assert np.linalg.norm(c[:, :2], axis=1).min() > 0.28  # the contact ring is on the rock's side


def test_too_sparse_cloud_gives_a_status_not_an_alpha() -> None:
    cloud = sample_cloud(box(0.5, 0.5, 1.5), np.random.default_rng(0), rock_spacing=0.2, ground_spacing=0.4)
    r = FragilityAnalyzer().step(cloud, np.random.default_rng(0))
    assert r.status == "too_sparse" and r.alpha is None and r.volume is None and r.reason


def test_rock_without_ground_has_no_alpha() -> None:
    cloud = sample_cloud(box(0.5, 0.5, 1.5), np.random.default_rng(0), ground_margin=0.0)
    cloud = cloud[cloud[:, 2] > 0.2]  # the rock alone, cropped above its base
    r = FragilityAnalyzer(surface="convex_hull").step(cloud, np.random.default_rng(0))
    assert r.status in ("no_ground", "no_base") and r.alpha is None


def test_rock_whose_base_was_not_seen_has_no_alpha() -> None:
    cloud = sample_cloud(box(0.5, 0.5, 1.5), np.random.default_rng(0))
    keep = (cloud[:, 2] < 0.01) | (cloud[:, 2] > 0.4)  # ground, and the rock from 0.4 m up
    r = FragilityAnalyzer(surface="convex_hull").step(cloud[keep], np.random.default_rng(0))
    assert r.status == "no_base" and r.alpha is None and "base" in r.reason


def test_rock_on_a_pedestal_is_cut_at_the_neck() -> None:
    rng = np.random.default_rng(3)
    pedestal = sample_cloud(box(0.8, 0.8, 0.6), rng)
    neck = sample_cloud(box(0.2, 0.2, 0.1), rng, ground_margin=0.0)
    neck = neck[neck[:, 2] > 0.0] + [0, 0, 0.6]
    rock = sample_cloud(box(0.6, 0.6, 0.9), rng, ground_margin=0.0)
    rock = rock[rock[:, 2] > 0.0] + [0, 0, 0.7]
    # The overhang's underside, seen from the side below it, outside the neck.
    under = rng.uniform(-0.3, 0.3, size=(3000, 2))
    under = under[np.abs(under).max(axis=1) > 0.1]
    cloud = np.vstack([pedestal, neck, rock, np.column_stack([under, np.full(len(under), 0.7)])])
    r = FragilityAnalyzer(surface="convex_hull").step(cloud, np.random.default_rng(0))
    assert r.ok, r.reason
    assert r.on_pedestal
    # It sits on the pedestal's top (0.6 m), the neck column being part of the rock.
    assert r.contact_z is not None and 0.58 < r.contact_z < 0.72
    assert r.centre_of_mass is not None and r.centre_of_mass[2] > 0.9


def test_extrapolation_removes_the_lean_bias() -> None:
    # Without moving the contact band down the flanks, a flank leaning out
    # puts the contact too far out; the cone's flank leans in.
    vertices = cone(0.4, 1.2)
    cloud = sample_cloud(vertices, np.random.default_rng(1))
    exact = np.degrees(exact_alpha(vertices))
    plain = FragilityAnalyzer(surface="convex_hull")
    plain._segmenter = lambda tol: Segmenter(tol, 1.0, 0.6, 200, extrapolate=False,
                                                            flank_band=0.0)  # type: ignore[method-assign]
    raw = plain.step(cloud, np.random.default_rng(0))
    fixed = FragilityAnalyzer(surface="convex_hull").step(cloud, np.random.default_rng(0))
    assert raw.alpha_deg is not None and fixed.alpha_deg is not None
    assert abs(fixed.alpha_deg - exact) < 0.5 < abs(raw.alpha_deg - exact)


def test_closed_check_accepts_balanced_and_refuses_open_meshes() -> None:
    from pbrcli.analysis.solid import _closed, convex_hull_mesh

    _, tris = convex_hull_mesh(box(1.0, 1.0, 1.0))
    assert _closed(tris)
    assert not _closed(tris[1:])  # one face missing: a hole


def _rock_over_pedestal(gap: float) -> np.ndarray:
    rng = np.random.default_rng(5)
    pedestal = sample_cloud(box(0.9, 0.9, 0.6), rng)
    hidden = (np.abs(pedestal[:, :2]).max(axis=1) < 0.25) & (pedestal[:, 2] > 0.59)
    pedestal = pedestal[~hidden]  # the seat under the rock is never seen
    rock = sample_cloud(box(0.5, 0.5, 0.8), rng, ground_margin=0.0)
    rock = rock[rock[:, 2] > gap] + [0, 0, 0.6]  # its lowest `gap` m not reconstructed
    return np.vstack([pedestal, rock])


def test_rock_not_joined_to_its_pedestal_sits_on_the_pedestal_top() -> None:
    r = FragilityAnalyzer(surface="convex_hull").step(_rock_over_pedestal(0.04), np.random.default_rng(0))
    assert r.ok, r.reason
    assert r.on_pedestal and r.contact_z == pytest.approx(0.6, abs=0.01)
    assert r.contact_area == pytest.approx(0.25, rel=0.1)


def test_rock_far_above_its_pedestal_has_no_base() -> None:
    r = FragilityAnalyzer(surface="convex_hull").step(_rock_over_pedestal(0.2), np.random.default_rng(0))
    assert r.status == "no_base" and r.alpha is None
    assert "pedestal" in r.reason and "0.2" in r.reason


def test_error_bar_gives_no_alpha_for_a_contact_that_misses_the_plumb_point() -> None:
    # The error bar's alphas follow the main result's rule: a plumb point outside the contact
    # found (a contact seen in part) gives None, never a made-up 0.
    cloud = sample_cloud(box(0.5, 0.5, 1.5), np.random.default_rng(1))
    a = FragilityAnalyzer(surface="convex_hull")
    inside = a._alpha_at(cloud, 0.03, np.array([0.0, 0.0, 0.75]), np.random.default_rng(0), None)
    outside = a._alpha_at(cloud, 0.03, np.array([1.0, 0.0, 0.75]), np.random.default_rng(0), None)
    assert inside is not None and np.degrees(inside) == pytest.approx(18.43, abs=0.5)
    assert outside is None
