"""Closed triangle meshes for simulated rocks, and their mass properties.

A mesh is a :class:`Mesh`: ``vertices`` (N, 3) metres, ``triangles`` (M, 3)
vertex indices wound counter-clockwise seen from outside (so the outward
normal is ``(v1 - v0) x (v2 - v0)``), and per-vertex ``colors`` (N, 3) in
[0, 1]. Rocks are superquadrics

    x = a cos^e1(eta) cos^e2(omega),  y = b cos^e1(eta) sin^e2(omega),
    z = c sin^e1(eta)                  (signed powers)

with a smooth random radial perturbation, optionally tilted, then cut flat
by a horizontal plane (the vertices beyond the plane are moved onto it),
which gives a balanced rock its small flat basal contact and a pedestal its
flat top. The perturbation is radial from the centre, so the surface stays
star-shaped and closed. Mass properties come from
:func:`pbrcli.analysis.solid.mesh_mass_properties`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int32]


@dataclass(frozen=True)
class Mesh:
    """A closed triangle mesh with vertex colours (metres; colours RGB in [0, 1])."""

    vertices: FloatArray
    triangles: IntArray
    colors: FloatArray

    def translated(self, offset: FloatArray) -> Mesh:
        """The same mesh moved by ``offset`` (3,) m."""
        return Mesh(self.vertices + np.asarray(offset, dtype=float), self.triangles, self.colors)


def _spow(x: FloatArray, e: float) -> FloatArray:
    """Signed power ``sign(x) |x|^e``."""
    return np.asarray(np.sign(x) * np.abs(x) ** e)


def sphere_grid(n_lat: int, n_lon: int) -> tuple[FloatArray, FloatArray, IntArray]:
    """Latitude/longitude parameters (rad) of a closed UV sphere and its triangles.

    Returns ``eta`` (N,), ``omega`` (N,) and outward-wound triangles; vertex 0
    is the south pole, vertex N-1 the north pole, rings of ``n_lon`` between.
    """
    eta_rings = np.linspace(-np.pi / 2, np.pi / 2, n_lat + 2)[1:-1]
    omega_ring = np.linspace(-np.pi, np.pi, n_lon, endpoint=False)
    eta = np.concatenate([[-np.pi / 2], np.repeat(eta_rings, n_lon), [np.pi / 2]])
    omega = np.concatenate([[0.0], np.tile(omega_ring, n_lat), [0.0]])
    n = len(eta)
    j = np.arange(n_lon)
    jn = (j + 1) % n_lon
    tris = [np.stack([np.zeros(n_lon, int), 1 + jn, 1 + j], axis=1)]
    for i in range(n_lat - 1):
        a = 1 + i * n_lon + j
        b = 1 + i * n_lon + jn
        c = 1 + (i + 1) * n_lon + j
        d = 1 + (i + 1) * n_lon + jn
        tris.append(np.stack([a, b, d], axis=1))
        tris.append(np.stack([a, d, c], axis=1))
    top = 1 + (n_lat - 1) * n_lon
    tris.append(np.stack([np.full(n_lon, n - 1), top + j, top + jn], axis=1))
    return eta, omega, np.concatenate(tris).astype(np.int32)


def radial_noise(directions: FloatArray, rng: np.random.Generator, amplitude: float,
                 n_waves: int = 12) -> FloatArray:
    """A smooth random field on the unit sphere: sum of plane waves in the direction.

    ``f(d) = amplitude * sum_k w_k sin(k_k (d . u_k) + phi_k) / sqrt(sum w_k^2)``
    with random unit ``u_k``, frequencies 1.5 to 6 (rad per unit of d) and
    weights falling with frequency, so bumps are a few tenths of the rock.
    """
    u = rng.normal(size=(n_waves, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    freq = rng.uniform(1.5, 6.0, n_waves)
    phase = rng.uniform(0, 2 * np.pi, n_waves)
    weight = 1.0 / freq
    field = np.sin(directions @ u.T * freq + phase) @ weight
    return np.asarray(amplitude * field / np.sqrt(np.sum(weight**2)))


def superquadric(semi_axes: tuple[float, float, float], exponents: tuple[float, float],
                 rng: np.random.Generator, noise: float = 0.06, n_lat: int = 32,
                 n_lon: int = 64) -> FloatArray:
    """Vertices (N, 3) m of a noisy superquadric centred at the origin (triangles: :func:`sphere_grid`).

    Exponents below 1 are boxy, 1 is an ellipsoid, above 1 pinched.
    ``noise`` is the relative std of the radial perturbation.
    """
    a, b, c = semi_axes
    e1, e2 = exponents
    eta, omega, _ = sphere_grid(n_lat, n_lon)
    ce, se = np.cos(eta), np.sin(eta)
    ce[0] = ce[-1] = 0.0  # exact poles
    x = a * _spow(ce, e1) * _spow(np.cos(omega), e2)
    y = b * _spow(ce, e1) * _spow(np.sin(omega), e2)
    z = c * _spow(se, e1)
    v = np.stack([x, y, z], axis=1)
    r = np.linalg.norm(v, axis=1, keepdims=True)
    d = v / np.maximum(r, 1e-12)
    return np.asarray(v * (1.0 + radial_noise(d, rng, noise))[:, None])


def rotation_tilt(tilt: float, azimuth: float, yaw: float) -> FloatArray:
    """Rotation (3x3): yaw about z, then a tilt of ``tilt`` rad about the horizontal axis at ``azimuth``."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    k = np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    rt = np.eye(3) + np.sin(tilt) * kx + (1 - np.cos(tilt)) * kx @ kx  # Rodrigues
    return np.asarray(rt @ rz)


def flatten_below(vertices: FloatArray, z_cut: float) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Move every vertex below ``z_cut`` onto the plane z = z_cut; also return which moved.

    The clamped surface is the mesh's intersection with the half-space for a
    convex shape, and a closed (possibly locally degenerate) surface in any
    case, so signed-tetrahedra mass properties stay exact for it.
    """
    moved = vertices[:, 2] < z_cut
    out = vertices.copy()
    out[moved, 2] = z_cut
    return out, moved


def undercut(vertices: FloatArray, facet: NDArray[np.bool_], z_cut: float, flank_deg: float,
             ) -> FloatArray:
    """Raise the underside around a flat basal facet so that it leaves the seat at ``flank_deg``.

    Each vertex at horizontal distance ``s`` (m) outside the facet's convex
    outline is lifted to at least ``z_cut + s tan(flank_deg)``: the rock then
    meets its seat along a clear edge, as an eroded PBR does, instead of
    hovering a millimetre above it for centimetres beyond the facet, where
    the contact (and so alpha) would be defined by less than any sensor
    resolves. The lower surface stays a graph over the ground for a
    star-shaped rock, so the mesh remains closed and unfolded.
    ``flank_deg = 0`` leaves the rock as it is.
    """
    if flank_deg <= 0.0:
        return vertices.copy()
    distance = polygon_distance(vertices[:, :2], vertices[facet, :2])
    out = vertices.copy()
    out[:, 2] = np.maximum(out[:, 2], z_cut + np.tan(np.radians(flank_deg)) * distance)
    out[facet, 2] = z_cut
    return out


def polygon_distance(points: FloatArray, outline_points: FloatArray) -> FloatArray:
    """Horizontal distance (m) from each xy point to the convex hull of ``outline_points``; 0 inside.

    Outside a convex polygon the distance is the smallest distance to one of
    its edges taken as segments (vectorised over points x edges).
    """
    from scipy.spatial import ConvexHull

    hull = ConvexHull(outline_points)
    a = outline_points[hull.vertices]
    ab = np.roll(a, -1, axis=0) - a
    t = np.clip(np.einsum("pej,ej->pe", points[:, None, :] - a[None], ab) / np.einsum("ej,ej->e", ab, ab),
                0.0, 1.0)
    dist = np.linalg.norm(points[:, None, :] - (a[None] + t[..., None] * ab[None]), axis=2).min(axis=1)
    inside = np.all(points @ hull.equations[:, :2].T + hull.equations[:, 2] <= 0.0, axis=1)
    return np.where(inside, 0.0, dist)


def flatten_above(vertices: FloatArray, z_cut: float) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Move every vertex above ``z_cut`` onto the plane z = z_cut; also return which moved."""
    moved = vertices[:, 2] > z_cut
    out = vertices.copy()
    out[moved, 2] = z_cut
    return out, moved


def rock_colors(vertices: FloatArray, rng: np.random.Generator, base: tuple[float, float, float],
                speckle: float = 0.18) -> FloatArray:
    """Granite-like vertex colours: a base colour, smooth mottling and per-vertex speckle.

    Speckle makes image features for structure-from-motion; mottling makes
    large regions distinguishable. Values in [0, 1].
    """
    centre = vertices.mean(axis=0)
    d = vertices - centre
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    mottle = radial_noise(d, rng, 0.15)
    grain = rng.normal(0.0, speckle, len(vertices))
    crystals = np.where(rng.uniform(size=len(vertices)) < 0.08, -0.35, 0.0)  # dark mica
    shade = 1.0 + mottle + grain + crystals
    return np.asarray(np.clip(np.asarray(base)[None, :] * shade[:, None], 0.0, 1.0))


def box(size: tuple[float, float, float]) -> tuple[FloatArray, IntArray]:
    """An axis-aligned box (vertices, outward triangles) with its base centred at the origin."""
    sx, sy, sz = (s / 2.0 for s in size)
    v = np.array([[x, y, z] for z in (0.0, 2 * sz) for y in (-sy, sy) for x in (-sx, sx)])
    faces = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    tris = [(a, b, c) for a, b, c, d in faces] + [(a, c, d) for a, b, c, d in faces]
    return v.astype(float), np.array(tris, dtype=np.int32)


def cylinder(radius: float, height: float, n: int = 64) -> tuple[FloatArray, IntArray]:
    """A closed vertical prism of ``n`` sides inscribed in a cylinder, base centred at the origin."""
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=1)
    v = np.concatenate([np.c_[ring, np.zeros(n)], np.c_[ring, np.full(n, height)],
                        [[0.0, 0.0, 0.0], [0.0, 0.0, height]]])
    j = np.arange(n)
    jn = (j + 1) % n
    side = np.concatenate([np.stack([j, jn, n + jn], 1), np.stack([j, n + jn, n + j], 1)])
    bottom = np.stack([np.full(n, 2 * n), jn, j], 1)
    top = np.stack([np.full(n, 2 * n + 1), n + j, n + jn], 1)
    return v, np.concatenate([side, bottom, top]).astype(np.int32)
