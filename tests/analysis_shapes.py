"""Synthetic PBR clouds with known answers: convex solids standing on a ground patch.

A solid is a convex polytope given by its vertices; the cloud samples its
surface uniformly by area (except the face on the ground, which a camera
never sees) plus a ground disc around it with the footprint left out.
Exact volume and centre of mass come from a Delaunay tetrahedralisation of
the vertices (independent of pbrcli's mesh code).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, Delaunay

FloatArray = NDArray[np.float64]


def box(wx: float, wy: float, h: float) -> FloatArray:
    """Vertices of an axis-aligned box standing on z = 0, centred on the z axis."""
    x, y = wx / 2, wy / 2
    return np.array([[sx * x, sy * y, z] for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, h)])


def cylinder(r: float, h: float, n: int = 256) -> FloatArray:
    """Vertices of an n-gon prism approximating a cylinder of radius r, height h."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    return np.vstack([np.column_stack([ring, np.zeros(n)]), np.column_stack([ring, np.full(n, h)])])


def cone(r: float, h: float, n: int = 256) -> FloatArray:
    """Vertices of an n-gon pyramid approximating a cone of base radius r, height h."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    base = np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(n)])
    return np.vstack([base, [[0.0, 0.0, h]]])


def tilted_box(wx: float, wy: float, h: float, tilt_deg: float, sink: float) -> FloatArray:
    """A box tilted about y by ``tilt_deg``, sunk ``sink`` m into the ground and cut at z = 0."""
    v = box(wx, wy, h)
    v[:, 2] -= h / 2
    t = np.radians(tilt_deg)
    rot = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
    v = v @ rot.T
    v[:, 2] -= v[:, 2].min() + sink
    # Clip the convex solid at z = 0: hull of vertices above plus edge crossings.
    hull = ConvexHull(v)
    keep = [p for p in v if p[2] >= 0]
    for simplex in hull.simplices:
        for i in range(3):
            a, b = v[simplex[i]], v[simplex[(i + 1) % 3]]
            if (a[2] < 0) != (b[2] < 0):
                s = a[2] / (a[2] - b[2])
                keep.append(a + s * (b - a))
    out = np.array(keep)
    out[np.abs(out[:, 2]) < 1e-12, 2] = 0.0
    return out


def exact_mass_properties(vertices: FloatArray) -> tuple[float, FloatArray]:
    """Volume and centroid of the convex hull of ``vertices`` by Delaunay tetrahedra."""
    tet = vertices[Delaunay(vertices).simplices]
    a, b, c, d = tet[:, 0], tet[:, 1], tet[:, 2], tet[:, 3]
    vol = np.abs(np.einsum("ij,ij->i", b - a, np.cross(c - a, d - a))) / 6
    return float(vol.sum()), (vol[:, None] * (a + b + c + d) / 4).sum(axis=0) / vol.sum()


def footprint(vertices: FloatArray) -> FloatArray:
    """Counter-clockwise polygon (K, 2) of the solid's face on z = 0."""
    xy = vertices[np.abs(vertices[:, 2]) < 1e-9, :2]
    return xy[ConvexHull(xy).vertices]


def exact_alpha(vertices: FloatArray) -> float:
    """Minimum tipping angle (rad) of the solid on its z = 0 face."""
    _, com = exact_mass_properties(vertices)
    poly = footprint(vertices)
    a, b = poly, np.roll(poly, -1, axis=0)
    e = b - a
    n = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.linalg.norm(e, axis=1)[:, None]
    d = np.einsum("ij,ij->i", a - com[:2], n)
    return float(np.arctan(d.min() / com[2]))


def sample_cloud(vertices: FloatArray, rng: np.random.Generator, rock_spacing: float = 0.012,
                 ground_spacing: float = 0.025, ground_margin: float = 1.2,
                 offset: FloatArray | None = None, noise: float = 0.0) -> FloatArray:
    """Surface samples of the solid (no bottom face) and of a ground disc around it (m)."""
    hull = ConvexHull(vertices)
    tri = vertices[hull.simplices]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(normal, axis=1)
    on_ground = np.all(np.abs(tri[:, :, 2]) < 1e-9, axis=1)
    area[on_ground] = 0.0
    n = int(area.sum() / rock_spacing**2)
    f = rng.choice(len(tri), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[f]
    rock = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    radius = np.linalg.norm(vertices[:, :2], axis=1).max() + ground_margin
    m = int(np.pi * radius**2 / ground_spacing**2)
    r = radius * np.sqrt(rng.random(m))
    a = rng.random(m) * 2 * np.pi
    g = np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(m)])
    poly = footprint(vertices)
    pa, pb = poly, np.roll(poly, -1, axis=0)
    cross = (pb[:, 0] - pa[:, 0])[None] * (g[:, 1:2] - pa[:, 1][None]) - \
        (pb[:, 1] - pa[:, 1])[None] * (g[:, 0:1] - pa[:, 0][None])
    g = g[~(cross > 0).all(axis=1)]
    cloud = np.vstack([rock, g])
    if noise > 0:
        cloud += rng.normal(0, noise, cloud.shape)
    if offset is not None:
        cloud += offset
    return cloud
