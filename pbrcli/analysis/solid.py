"""The balanced rock as a solid: closed underside, watertight surface, mass properties.

A reconstruction sees the rock's sides and top but not the face it rests on.
:func:`close_underside` fills the contact outline with points on the contact
plane, so that the cloud bounds a solid. :func:`watertight_surface` meshes it
with Open3D's screened Poisson reconstruction, and falls back to the convex
hull when Poisson does not give a closed, plausible surface (it says which).

Mass properties of a closed triangle mesh with outward faces, uniform density
(divergence theorem over the tetrahedra from the origin to each face
``(a, b, c)``):

    V = sum_f (a . (b x c)) / 6,      c_m = sum_f V_f (a + b + c) / 4 / V.

Lengths in metres, volumes in m^3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Solid:
    """A closed surface and its mass properties (uniform density).

    ``method`` is ``"poisson"`` or ``"convex_hull"``; ``note`` says why
    Poisson was not used when it was asked for. ``axes`` (3, 3) has the
    principal axes of the solid as rows, the one nearest vertical first;
    ``extents`` (3,) the solid's length along each (m).
    """

    vertices: FloatArray
    triangles: IntArray
    method: str
    volume: float
    centre_of_mass: FloatArray
    axes: FloatArray
    extents: FloatArray
    note: str = ""


def close_underside(rock: FloatArray, outline: FloatArray, contact_z: float, spacing: float) -> FloatArray:
    """Rock points plus a grid of points filling the convex ``outline`` (K, 2) at ``contact_z``.

    The grid step is ``spacing`` (m); the outline's own vertices are added so
    that the closed solid reaches the whole contact.
    """
    lo, hi = outline.min(axis=0), outline.max(axis=0)
    step = max(spacing, 1e-3)
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + step, step), np.arange(lo[1], hi[1] + step, step))
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    a, b = outline, np.roll(outline, -1, axis=0)
    # Inside a counter-clockwise convex polygon: left of every edge.
    cross = (b[:, 0] - a[:, 0])[None, :] * (grid[:, 1:2] - a[:, 1][None, :]) - \
        (b[:, 1] - a[:, 1])[None, :] * (grid[:, 0:1] - a[:, 0][None, :])
    inside = grid[(cross >= 0).all(axis=1)]
    floor_xy = np.vstack([inside, outline])
    floor = np.column_stack([floor_xy, np.full(len(floor_xy), contact_z)])
    return np.vstack([np.asarray(rock, dtype=float), floor])


def mesh_mass_properties(vertices: FloatArray, triangles: IntArray) -> tuple[float, FloatArray]:
    """Volume (m^3) and centre of mass (3,) of a closed mesh with outward faces (uniform density)."""
    ref = vertices.mean(axis=0)  # about a nearby point: less cancellation than about the origin
    a, b, c = (vertices[triangles[:, i]] - ref for i in range(3))
    v = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    volume = float(v.sum())
    if abs(volume) < 1e-15:
        return 0.0, ref
    com = (v[:, None] * (a + b + c)).sum(axis=0) / (4.0 * volume) + ref
    return abs(volume), com


def convex_hull_mesh(points: FloatArray) -> tuple[FloatArray, IntArray]:
    """Convex hull of ``points`` (N, 3) as vertices and outward-oriented triangles."""
    hull = ConvexHull(points)
    tris = hull.simplices.astype(np.int64)
    inner = points[hull.vertices].mean(axis=0)
    a, b, c = (points[tris[:, i]] for i in range(3))
    outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a - inner) >= 0
    tris[~outward] = tris[~outward][:, [0, 2, 1]]
    return np.asarray(points, dtype=float), tris


def poisson_mesh(points: FloatArray, spacing: float, depth: int = 7) -> tuple[FloatArray, IntArray]:
    """Open3D screened Poisson surface of ``points`` with normals pointing away from their centroid.

    Run on one thread so that the same points give the same mesh on every run.
    """
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4.0 * spacing, max_nn=30))
    normals = np.asarray(pcd.normals)
    # Rocks are nearly star-shaped about their centroid: outward = away from it.
    flip = np.einsum("ij,ij->i", normals, points - points.mean(axis=0)) < 0
    normals[flip] *= -1
    pcd.normals = o3d.utility.Vector3dVector(normals)
    # One thread: Open3D's multi-threaded Poisson sums in a varying order, and the volume and
    # centre of mass (so alpha) then differ in the 8th digit between runs of the same cloud.
    mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=depth, linear_fit=True,
                                                                        n_threads=1)
    return np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.triangles, dtype=np.int64)


def _closed(triangles: IntArray) -> bool:
    """Whether the faces bound a volume: every directed edge a->b is matched by as many b->a.

    That is what the divergence theorem needs; Poisson surfaces sometimes
    have a few edges shared by four faces, which are still balanced.
    """
    if len(triangles) == 0:
        return False
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    forward = e[:, 0] < e[:, 1]
    key = np.sort(e, axis=1)
    edges, inverse = np.unique(key, axis=0, return_inverse=True)
    balance = np.bincount(inverse.ravel(), np.where(forward, 1.0, -1.0), len(edges))
    return bool(np.all(balance == 0))


def principal_axes(vertices: FloatArray, triangles: IntArray) -> tuple[FloatArray, FloatArray]:
    """Principal axes of the solid (rows) and its extents along them (m).

    The axes are the eigenvectors of the solid's second moment about its
    centroid (uniform density, summed over the tetrahedra ``(r, a, b, c)`` of
    each face with a nearby reference ``r``: ``int x x^T dV = V/20 (S S^T +
    sum_i v_i v_i^T)``, ``S = sum_i v_i``). The first row is the axis nearest
    vertical (pointing up); its extent is the height. Perpendicular to it the
    two widths are the minimum caliper width of the solid's projection and
    the extent at right angles to that direction (a square section gives its
    side, whatever its eigenvectors), largest first.
    """
    ref = vertices.mean(axis=0)
    tet = np.stack([vertices[triangles[:, i]] - ref for i in range(3)], axis=1)  # (F, 3, 3), r at 0
    vol = np.einsum("ij,ij->i", tet[:, 0], np.cross(tet[:, 1], tet[:, 2])) / 6.0
    total = vol.sum()
    s = tet.sum(axis=1)
    second = (vol[:, None, None] / 20.0 * (np.einsum("fi,fj->fij", s, s) + np.einsum("fki,fkj->fij", tet, tet))).sum(axis=0)
    mean = (vol[:, None] * s).sum(axis=0) / (4.0 * total)
    cov = second / total - np.outer(mean, mean)
    _, vecs = np.linalg.eigh(cov)
    axes = vecs.T
    vertical = int(np.argmax(np.abs(axes[:, 2])))
    up = axes[vertical] * np.sign(axes[vertical, 2])
    proj = vertices @ up
    height = float(proj.max() - proj.min())
    # Widths in the plane perpendicular to the height axis, by rotating calipers.
    e1 = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    flat = np.stack([vertices @ e1, vertices @ e2], axis=1)
    hull = flat[ConvexHull(flat).vertices]
    edge = np.roll(hull, -1, axis=0) - hull
    edge /= np.linalg.norm(edge, axis=1)[:, None]
    normal = np.stack([-edge[:, 1], edge[:, 0]], axis=1)
    across = hull @ normal.T
    widths = across.max(axis=0) - across.min(axis=0)
    k = int(np.argmin(widths))
    along = hull @ edge[k]
    w_min, w_other = float(widths[k]), float(along.max() - along.min())
    n3 = normal[k, 0] * e1 + normal[k, 1] * e2
    d3 = edge[k, 0] * e1 + edge[k, 1] * e2
    rows = np.stack([up, d3, n3]) if w_other >= w_min else np.stack([up, n3, d3])
    return rows, np.array([height, max(w_other, w_min), min(w_other, w_min)])


class SolidBuilder:
    """Build the solid of a rock from its closed cloud.

    ``method`` is ``"poisson"`` (with the convex hull as fallback) or
    ``"convex_hull"``. A Poisson surface is kept only when it is closed and
    its volume lies between ``0.5`` and ``1.05`` times the hull's (Poisson
    may bulge a little past the points, never far).
    """

    def __init__(self, method: str = "poisson", poisson_depth: int = 7) -> None:
        if method not in ("poisson", "convex_hull"):
            raise ValueError(f"unknown surface method {method!r}")
        self.method = method
        self.depth = poisson_depth

    def step(self, closed_points: FloatArray, spacing: float) -> Solid:
        """Mesh ``closed_points`` (N, 3) m and compute volume, centre of mass, axes."""
        pts = np.asarray(closed_points, dtype=float)
        try:
            hv, ht = convex_hull_mesh(pts)
        except QhullError as exc:
            raise ValueError("the rock's points span no volume") from exc
        hull_volume, hull_com = mesh_mass_properties(hv, ht)
        verts, tris, method, note = hv, ht, "convex_hull", ""
        volume, com = hull_volume, hull_com
        if self.method == "poisson":
            pv, pt = poisson_mesh(pts, spacing, self.depth)
            if not _closed(pt):
                note = "Poisson surface not closed"
            else:
                p_volume, p_com = mesh_mass_properties(pv, pt)
                if 0.5 * hull_volume <= p_volume <= 1.05 * hull_volume:
                    verts, tris, method, volume, com = pv, pt, "poisson", p_volume, p_com
                else:
                    note = f"Poisson volume {p_volume:.3g} m^3 implausible against hull {hull_volume:.3g} m^3"
        axes, extents = principal_axes(verts, tris)
        return Solid(verts, tris, method, volume, com, axes, extents, note)
