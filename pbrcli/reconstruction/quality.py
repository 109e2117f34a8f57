"""Quality of a reconstruction against a true surface (simulated worlds).

- accuracy: median distance (m) from the reconstructed points to the true
  surface (rock and ground mesh), by Open3D ``RaycastingScene.compute_distance``;
- completeness: the share of samples of the true rock surface (above the
  ground) that have a reconstructed point within ``tolerance`` (3 cm);
- base completeness: the same for the rock samples in the lowest ``band``
  (30 cm) above the contact, the part a fragility estimate needs most.

Rock samples are drawn uniformly by area (probability proportional to each
triangle's area, uniform barycentric coordinates) from a passed generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pbrcli.reconstruction.rgbd import to_tensor

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Quality:
    """Accuracy (m), completeness and base-band completeness (fractions in [0, 1]), and sample counts."""

    accuracy: float
    completeness: float
    base_completeness: float
    n_points: int
    n_samples: int
    n_base_samples: int


def sample_surface(vertices: FloatArray, triangles: NDArray[np.integer], n: int,
                   rng: np.random.Generator) -> FloatArray:
    """``n`` points uniformly distributed by area on a triangle mesh."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    face = rng.choice(len(triangles), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    # Square-root trick: uniform over the triangle's area.
    w0, w1, w2 = 1 - s, s * (1 - r2), s * r2
    return np.asarray(w0[:, None] * a[face] + w1[:, None] * b[face] + w2[:, None] * c[face])


def distances_to_mesh(points: FloatArray, vertices: FloatArray, triangles: NDArray[np.integer]) -> FloatArray:
    """Unsigned distance (m) of each point to the closest point of the mesh."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(to_tensor(vertices.astype(np.float32)), to_tensor(triangles.astype(np.uint32)))
    return np.asarray(scene.compute_distance(to_tensor(points.astype(np.float32))).numpy(), dtype=np.float64)


def measure(points: FloatArray, vertices: FloatArray, triangles: NDArray[np.integer],
            rock_triangles: NDArray[np.bool_], ground_z: float, rng: np.random.Generator,
            tolerance: float = 0.03, band: float = 0.30, n_samples: int = 20000,
            region: tuple[FloatArray, float] | None = None) -> Quality:
    """Accuracy and completeness of ``points`` (N, 3) against the true mesh.

    ``rock_triangles`` marks the rock faces of the mesh; rock samples below
    ``ground_z`` (buried) are not counted. ``region`` = (centre xy, radius)
    limits the accuracy to reconstructed points within that horizontal
    distance (the cropped cloud), when given.
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    if region is not None:
        c, r = region
        pts = pts[np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1]) <= r]
    if len(pts) == 0:
        return Quality(float("inf"), 0.0, 0.0, 0, 0, 0)
    acc = float(np.median(distances_to_mesh(pts, vertices, triangles)))
    samples = sample_surface(vertices, triangles[rock_triangles], n_samples, rng)
    samples = samples[samples[:, 2] > ground_z + 1e-3]
    near, _ = cKDTree(pts).query(samples, k=1, distance_upper_bound=tolerance)
    hit = np.isfinite(near)
    base = samples[:, 2] <= ground_z + band
    comp = float(hit.mean()) if len(samples) else 0.0
    base_comp = float(hit[base].mean()) if base.any() else 0.0
    return Quality(acc, comp, base_comp, len(pts), int(len(samples)), int(base.sum()))


def align_to_mesh(points: FloatArray, vertices: FloatArray, triangles: NDArray[np.integer],
                  rng: np.random.Generator, max_distance: tuple[float, ...] = (0.3, 0.1, 0.03, 0.01),
                  n_samples: int = 50000, region: tuple[FloatArray, float] | None = None) -> FloatArray:
    """Rigid transform (4, 4) that best fits ``points`` onto the mesh (point-to-plane ICP, coarse to fine).

    ``region`` = (centre xy, radius) limits the mesh to that horizontal
    distance (plus the largest matching distance). Used to separate the shape error of a reconstruction from its placement
    error: a drift of the logged poses common to a whole pass moves the cloud
    rigidly and no refinement anchored to the log can remove it.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    tris = np.asarray(triangles)
    if region is not None:
        # Only the mesh near the target: a survey's terrain is far larger than one rock.
        c, r = region
        centroid = vertices[tris].mean(axis=1)
        tris = tris[np.hypot(centroid[:, 0] - c[0], centroid[:, 1] - c[1]) <= r + max(max_distance)]
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sample_surface(vertices, tris, n_samples, rng)))
    target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.05, max_nn=30))
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    source = source.voxel_down_sample(0.02)
    T = np.eye(4)
    for d in max_distance:
        T = reg.registration_icp(source, target, d, T, reg.TransformationEstimationPointToPlane(),
                                 reg.ICPConvergenceCriteria(max_iteration=50)).transformation
    return np.asarray(T, dtype=np.float64)
