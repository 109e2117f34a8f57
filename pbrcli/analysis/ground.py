"""Building blocks of the segmentation: point spacing, ground planes, connected parts, width profiles.

Lengths in metres; planes ``n . p + d = 0`` with ``n`` a unit normal pointing up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class GroundPlane:
    """The plane ``normal . p + offset = 0`` (``normal`` unit, pointing up)."""

    normal: FloatArray
    offset: float
    n_inliers: int

    def height(self, points: FloatArray) -> FloatArray:
        """Signed height (m) of ``points`` (N, 3) above the plane, along its normal."""
        return np.asarray(points, dtype=float) @ self.normal + self.offset

    def z_at(self, xy: FloatArray) -> FloatArray:
        """The plane's z (m) below the horizontal positions ``xy`` (N, 2) or (2,)."""
        xy = np.asarray(xy, dtype=float)
        n = self.normal
        return np.asarray(-(self.offset + xy[..., 0] * n[0] + xy[..., 1] * n[1]) / n[2])

    @property
    def slope_deg(self) -> float:
        """Slope of the ground from horizontal, degrees."""
        return float(np.degrees(np.arccos(np.clip(self.normal[2], -1.0, 1.0))))


def point_spacing(points: FloatArray, sample: int = 3000) -> float:
    """Median nearest-neighbour distance (m) over at most ``sample`` evenly chosen points."""
    pts = np.asarray(points, dtype=float)
    if len(pts) < 2:
        return float("nan")
    tree = cKDTree(pts)
    idx = np.linspace(0, len(pts) - 1, min(sample, len(pts))).astype(int)
    d, _ = tree.query(pts[idx], k=2)
    return float(np.median(d[:, 1]))


def fit_ground_plane(candidates: FloatArray, tolerance: float, rng: np.random.Generator,
                     max_slope_deg: float = 30.0, iterations: int = 256,
                     max_below: float | None = None, below_margin: float = 0.1) -> GroundPlane | None:
    """RANSAC plane through ``candidates`` (N, 3), refined by least squares on its inliers.

    Each trial plane goes through three random candidates; planes steeper
    than ``max_slope_deg`` are discarded (a rock face is not ground); the
    plane with most points within ``tolerance`` (m) wins and is refitted as
    the SVD plane of its inliers, twice. With ``max_below`` (a fraction),
    trial planes with more than that share of the candidates lying more than
    ``below_margin`` (m) below them are discarded first: the ground is the
    lowest surface, not a terrace of a pedestal's skirt. ``None`` when no
    plane has at least three inliers.
    """
    pts = np.asarray(candidates, dtype=float)
    if len(pts) < 3:
        return None
    tri = pts[rng.integers(0, len(pts), size=(iterations, 3))]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    ok = norm > 1e-12
    normal = normal[ok] / norm[ok, None]
    normal *= np.sign(normal[:, 2:3] + 1e-300)
    keep = normal[:, 2] >= np.cos(np.radians(max_slope_deg))
    normal, base = normal[keep], tri[ok][keep, 0]
    if len(normal) == 0:
        return None
    offset = -np.einsum("ij,ij->i", normal, base)
    heights = pts @ normal.T + offset
    counts = (np.abs(heights) <= tolerance).sum(axis=0)
    if max_below is not None:
        counts = np.where((heights < -below_margin).mean(axis=0) <= max_below, counts, -1)
        if counts.max() < 0:
            return None
    best = int(np.argmax(counts))
    n, d = normal[best], float(offset[best])
    for _ in range(2):
        inl = pts[np.abs(pts @ n + d) <= tolerance]
        if len(inl) < 3:
            return None
        centre = inl.mean(axis=0)
        _, _, vt = np.linalg.svd(inl - centre, full_matrices=False)
        n = vt[2] * np.sign(vt[2, 2] + 1e-300)
        d = float(-n @ centre)
    n_in = int((np.abs(pts @ n + d) <= tolerance).sum())
    return GroundPlane(normal=n, offset=d, n_inliers=n_in)


def lower_envelope(points: FloatArray, cell: float) -> NDArray[np.intp]:
    """Indices of the lowest point in each occupied ``cell`` x ``cell`` (m) column of ``points`` (N, 3).

    Seen from above, a column over open terrain holds terrain; one over a
    rock or a pedestal's flank holds its lowest seen point, well above the
    terrain only where the ground under it is hidden. Sorted by index, so the
    result does not depend on the input's order beyond the points themselves.
    """
    keys = np.floor(points[:, :2] / cell).astype(np.int64)
    order = np.lexsort((points[:, 2], keys[:, 1], keys[:, 0]))
    k = keys[order]
    first = np.ones(len(k), dtype=bool)
    first[1:] = (k[1:] != k[:-1]).any(axis=1)
    return np.sort(order[first])


def component_labels(points: FloatArray, link: float) -> NDArray[np.int32]:
    """Label (N,) of each point's connected part: points joined by chains of links shorter than ``link`` (m)."""
    n = len(points)
    pairs = cKDTree(points).query_pairs(link, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return np.asarray(labels, dtype=np.int32)


def largest_component(points: FloatArray, link: float) -> BoolArray:
    """Mask of the largest set of ``points`` joined by links shorter than ``link`` (m)."""
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    labels = component_labels(points, link)
    return np.asarray(labels == np.argmax(np.bincount(labels)))


def top_component(points: FloatArray, heights: FloatArray, link: float, min_size: int) -> BoolArray:
    """Mask of the connected part (links shorter than ``link``) that reaches highest.

    Parts smaller than ``min_size`` points (stray points, twigs) are passed
    over unless nothing is larger. A balanced rock is the top of its stack,
    whether or not the reconstruction joined it to its pedestal.
    """
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    labels = component_labels(points, link)
    sizes = np.bincount(labels)
    top = np.full(len(sizes), -np.inf)
    np.maximum.at(top, labels, heights)
    top[sizes < min(min_size, sizes.max())] = -np.inf
    return np.asarray(labels == np.argmax(top))


def width_profile(points: FloatArray, slice_height: float, min_points: int = 6) -> tuple[FloatArray, FloatArray]:
    """Horizontal width along z: slice centres (m) and sqrt(convex-hull area) of each slice (m).

    Slices with fewer than ``min_points`` points or no area give NaN.
    """
    z = points[:, 2]
    edges = np.arange(z.min(), z.max() + slice_height, slice_height)
    which = np.clip(np.digitize(z, edges) - 1, 0, len(edges) - 2) if len(edges) > 1 else np.zeros(len(z), int)
    centres = 0.5 * (edges[:-1] + edges[1:]) if len(edges) > 1 else np.array([z.mean()])
    widths = np.full(len(centres), np.nan)
    for k in range(len(centres)):  # a few dozen slices: the loop is over slices, not points
        xy = points[which == k, :2]
        if len(xy) >= min_points:
            try:
                widths[k] = np.sqrt(ConvexHull(xy).volume)  # 2-D hull "volume" is its area
            except QhullError:
                pass
    return centres, widths


def find_neck(centres: FloatArray, widths: FloatArray, neck_ratio: float,
              margin: int = 2) -> int | None:
    """Index of the narrowest inner slice that is below ``neck_ratio`` of the widest on both sides."""
    best, best_ratio = None, neck_ratio
    n = len(widths)
    for k in range(margin, n - margin):
        if not np.isfinite(widths[k]):
            continue
        below, above = widths[:k], widths[k + 1:]
        if not (np.isfinite(below).any() and np.isfinite(above).any()):
            continue
        ratio = widths[k] / min(np.nanmax(below), np.nanmax(above))
        if ratio < best_ratio:
            best, best_ratio = k, ratio
    return best
