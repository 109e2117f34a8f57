"""Fragility of a real PBR scan (../shared/assets/real-rocks/double_rock_pbr.obj, GPL-3.0, not shipped).

The closed mesh is sampled like a dense reconstruction, sunk 2 cm into a
flat ground patch; the truth is computed from the mesh itself: the centre of
mass of the closed mesh and the mesh's section at the ground plane.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.path import Path as PolyPath
from scipy.spatial import ConvexHull

from pbrcli.analysis.fragility import FragilityAnalyzer
from pbrcli.analysis.solid import mesh_mass_properties
from pbrcli.analysis.tipping import min_tipping_angle

SINK = 0.02  # m


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    v, f = [], []
    for line in path.read_text().splitlines():
        if line.startswith("v "):
            v.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            f.append([int(x.split("/")[0]) - 1 for x in line.split()[1:4]])
    return np.array(v), np.array(f)


def test_double_rock_alpha_and_volume_against_its_mesh(shared_dir: Path) -> None:
    v, f = read_obj(shared_dir / "assets" / "real-rocks" / "double_rock_pbr.obj")
    rng = np.random.default_rng(0)
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    n = int(area.sum() / 0.012**2)
    k = rng.choice(len(f), n, p=area / area.sum())
    a, b = rng.random(n), rng.random(n)
    flip = a + b > 1
    a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
    pts = tri[k, 0] + a[:, None] * (tri[k, 1] - tri[k, 0]) + b[:, None] * (tri[k, 2] - tri[k, 0])
    plane = v[:, 2].min() + SINK
    rock = pts[pts[:, 2] > plane]
    # Ground disc, without the part under the rock.
    r, th = 1.8 * np.sqrt(rng.random(40000)), rng.random(40000) * 2 * np.pi
    ground = np.column_stack([r * np.cos(th), r * np.sin(th), np.full(40000, plane)])
    low = rock[rock[:, 2] < plane + 0.03, :2]
    ground = ground[~PolyPath(low[ConvexHull(low).vertices]).contains_points(ground[:, :2])]
    cloud = np.vstack([rock, ground])

    # Truth: mesh COM (the 2 cm cap below the ground moves it < 1 mm) and the mesh's section at the plane.
    volume, com = mesh_mass_properties(v, f)
    cut = []
    for i, j in ((0, 1), (1, 2), (2, 0)):
        p, q = tri[:, i], tri[:, j]
        s = (p[:, 2] - plane) * (q[:, 2] - plane) < 0
        u = (plane - p[s, 2]) / (q[s, 2] - p[s, 2])
        cut.append(p[s] + u[:, None] * (q[s] - p[s]))
    true_alpha = np.degrees(min_tipping_angle(np.vstack(cut)[:, :2], com, plane).alpha)
    assert 4.0 < true_alpha < 7.0  # the asset's documented 5 to 7 degrees, for this cut

    res = FragilityAnalyzer(surface="poisson").step(cloud, np.random.default_rng(0))
    assert res.ok, res.reason
    assert res.surface_method == "poisson"
    assert res.alpha_deg == pytest.approx(true_alpha, abs=0.5)
    assert res.volume == pytest.approx(volume, rel=0.03)
    assert res.centre_of_mass is not None
    np.testing.assert_allclose(res.centre_of_mass, com, atol=0.01)
