"""Scenario validation and world building of the simulator."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pbrcli.errors import ScenarioError
from pbrcli.sim.scenario import load_scenario, parse_scenario, shipped_scenarios
from pbrcli.sim.truth import world_truth
from pbrcli.sim.world import MIN_ALPHA_DEG, build_world

BASE = """
name = "t"
seed = 4
[area]
min = [-8.0, -6.0]
max = [8.0, 6.0]
margin = 4.0
resolution = 0.5
[[pbr]]
position = [0.0, 0.0]
size = 1.2
[[distractor]]
position = [4.0, 3.0]
size = 1.4
"""


def parse(text: str, tmp_path: Path | None = None) -> object:
    return parse_scenario(text, (tmp_path or Path("/nonexistent")) / "s.toml")


@pytest.mark.parametrize("text, problem", [
    ("bogus = 1\n" + BASE, "unknown key 'bogus'"),
    (BASE.replace("resolution = 0.5", "resolution = 0.5\ncolour = 1"), "unknown key 'area.colour'"),
    (BASE + "[[pbr]]\nposition = [0.5, 0.3]\nsize = 1.0\n", "pbr 2 at (0.5, 0.3) overlaps pbr 1"),
    (BASE + "[[distractor]]\nposition = [7.8, 0.0]\n", "distractor 2 at (7.8, 0) lies outside the area"),
    (BASE + "[[pbr]]\nposition = [-5.0, 0.0]\nmesh = \"missing.obj\"\n", "mesh file of pbr 2 not found"),
    (BASE.replace("size = 1.2", "size = -1.0"), "'pbr[1].size' = -1.0 is out of range"),
    (BASE.replace("position = [0.0, 0.0]", "position = [0.0]"), "must be a list of two numbers"),
    (BASE.replace("[[pbr]]\nposition = [0.0, 0.0]\nsize = 1.2\n", ""), "needs at least one [[pbr]]"),
    ("[area\n", "not a valid TOML file"),
])
def test_bad_scenarios_are_refused_with_the_problem(text: str, problem: str, tmp_path: Path) -> None:
    with pytest.raises(ScenarioError) as err:
        parse(text, tmp_path)
    assert problem in str(err.value)
    assert "s.toml" in str(err.value)


def test_unknown_scenario_name_lists_the_shipped_ones() -> None:
    with pytest.raises(ScenarioError, match="granite_dells"):
        load_scenario("no_such_scenario")


def test_shipped_scenarios_parse_and_build() -> None:
    names = shipped_scenarios()
    assert {"granite_dells", "blender_field"} <= set(names)
    assert len(load_scenario("blender_field").pbrs) == 7
    assert len(load_scenario("granite_dells").pbrs) == 1


def test_world_is_deterministic_and_pbrs_rest_stably() -> None:
    sc = parse(BASE)
    a, b = build_world(sc), build_world(sc)  # type: ignore[arg-type]
    np.testing.assert_array_equal(a.terrain.vertices, b.terrain.vertices)
    np.testing.assert_array_equal(a.pbrs[0].rock.vertices, b.pbrs[0].rock.vertices)
    truth = world_truth(a)
    assert truth == world_truth(b)
    p = truth["pbrs"][0]
    # The balanced rock rests with its centre of mass over its contact, on the pedestal top.
    assert p["alpha_deg"] >= MIN_ALPHA_DEG
    rock = a.pbrs[0].rock.vertices
    assert rock[:, 2].min() == pytest.approx(p["contact_z"])
    assert p["contact_z"] > p["ground_z"] + 0.5  # on the 0.6 m pedestal, not on the ground
    # The b-cylinder holds the rock.
    c = p["b_cylinder"]
    r = np.hypot(rock[:, 0] - c["centre"][0], rock[:, 1] - c["centre"][1])
    assert r.max() <= c["radius"] + 1e-6 and rock[:, 2].max() <= c["z_max"] + 1e-6
    # The ground at the local origin is z = 0 (the flight controller's frame).
    assert float(a.heightfield.height_at(np.array([[0.0, 0.0]]))[0]) == pytest.approx(0.0, abs=1e-9)


def test_seeds_change_the_world() -> None:
    import dataclasses

    sc = parse(BASE)
    a = build_world(sc)  # type: ignore[arg-type]
    b = build_world(dataclasses.replace(sc, seed=5))  # type: ignore[type-var]
    assert not np.array_equal(a.pbrs[0].rock.vertices, b.pbrs[0].rock.vertices)


def test_real_rock_mesh_as_a_pbr(shared_dir: Path, tmp_path: Path) -> None:
    mesh = shared_dir / "assets" / "real-rocks" / "sp1_granite_specimen.obj"
    text = BASE.replace("size = 1.2\n", f"size = 1.0\nmesh = \"{mesh}\"\n", 1)
    w = build_world(parse(text, tmp_path))  # type: ignore[arg-type]
    p = world_truth(w)["pbrs"][0]
    # The manifest gives about 0.12 m^3 for this specimen; the basal cut removes a little.
    assert 0.08 < p["volume"] < 0.13
    assert p["alpha_deg"] > 0.0


def test_open_mesh_file_is_refused(tmp_path: Path) -> None:
    from pbrcli.sim.shapes import box

    v, t = box((0.5, 0.5, 0.5))
    lines = [f"v {x} {y} {z}" for x, y, z in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in t[:-2]]
    (tmp_path / "open.obj").write_text("\n".join(lines) + "\n")
    sc = parse(BASE.replace("size = 1.2\n", "size = 1.2\nmesh = \"open.obj\"\n", 1), tmp_path)
    with pytest.raises(ScenarioError, match="not closed"):
        build_world(sc)  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", [1, 5])
def test_seeds_whose_rocks_come_down_on_a_corner_still_build(seed: int) -> None:
    # blender_field with seeds 1 and 5 once left a cut with fewer than three vertices under it
    # (no contact outline): `make evaluate`'s seed 1 crashed in `pbrmap simulate`.
    import dataclasses

    world = build_world(dataclasses.replace(load_scenario("blender_field"), seed=seed))
    for p in world_truth(world)["pbrs"]:
        assert p["alpha_deg"] >= MIN_ALPHA_DEG
    for pbr in world.pbrs:
        assert len(pbr.contact_xy) >= 3


def test_undercut_makes_the_contact_an_edge_at_the_flank_angle() -> None:
    from pbrcli.sim.shapes import polygon_distance, undercut

    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    pts = np.array([[0.5, 0.5], [2.0, 0.5], [2.0, 2.0], [-0.3, 0.2]])
    np.testing.assert_allclose(polygon_distance(pts, square), [0.0, 1.0, np.sqrt(2.0), 0.3], atol=1e-12)
    # A flat-bottomed slab whose underside hovers 1 mm above the seat beyond its 1 m facet.
    facet = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    rim = np.array([[1.2, 0.5, 0.001], [-0.4, 0.5, 0.001], [0.5, 0.5, 0.5]])
    v = np.vstack([facet, rim])
    mask = np.arange(len(v)) < 4
    out = undercut(v, mask, 0.0, 30.0)
    np.testing.assert_allclose(out[:4], facet)
    np.testing.assert_allclose(out[4:6, 2], np.tan(np.radians(30.0)) * np.array([0.2, 0.4]))
    assert out[6, 2] == 0.5  # above the flank already: untouched
    np.testing.assert_array_equal(undercut(v, mask, 0.0, 0.0), v)


def test_simulated_contact_is_well_defined() -> None:
    # With the default 30 deg undercut, the rock's section 2 mm above its seat gives nearly the
    # contact's alpha (without it: up to 2.3 deg more on the shipped scenarios, docs/fragility.md).
    from pbrcli.analysis.tipping import min_tipping_angle

    world = build_world(parse(BASE))  # type: ignore[arg-type]
    pbr = world.pbrs[0]
    truth = world_truth(world)["pbrs"][0]
    v, t = pbr.rock.vertices, pbr.rock.triangles
    rng = np.random.default_rng(0)
    f = rng.integers(0, len(t), 400_000)
    a, b = rng.random(len(f)), rng.random(len(f))
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    tri = v[t[f]]
    pts = tri[:, 0] + a[:, None] * (tri[:, 1] - tri[:, 0]) + b[:, None] * (tri[:, 2] - tri[:, 0])
    low = pts[pts[:, 2] <= truth["contact_z"] + 0.002, :2]
    alpha = np.degrees(min_tipping_angle(low, np.array(truth["centre_of_mass"]), truth["contact_z"]).alpha)
    assert 0.0 <= alpha - truth["alpha_deg"] < 0.6
