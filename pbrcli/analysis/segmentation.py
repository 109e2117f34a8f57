"""Segmentation of one PBR cloud: local ground, balanced rock, basal contact.

The input is the reconstruction of one target in the world (local ENU) frame,
z up, with the terrain around its base. The rule, in four steps (all lengths
in metres):

1. **Axis.** The rock's vertical axis passes through ``axis_xy`` when the
   caller knows it (the b-cylinder centre), else through the xy centroid of
   the points in the upper half of the cloud's z range (terrain is low, the
   rock is high). ``r_rock`` is the largest horizontal distance of those
   upper points from the axis.
2. **Ground.** Candidates are the points whose horizontal distance from the
   axis lies in ``[r_rock, r_rock + ground_radius]`` (a ring around the base;
   the inner part is widened to all points if the ring is too thin). A plane
   ``n . p + d = 0`` (``n`` unit, ``n_z > 0``, at most ``max_slope_deg`` from
   horizontal) is fitted by RANSAC with inlier band ``contact_tolerance / 2``
   and refined by least squares (SVD) on its inliers. It must be a surface
   around the rock: at least 30 inliers beyond ``r_rock`` (plus a margin), in
   at least 4 of 12 sectors of 30 degrees around the axis, and at most 10 %
   of the points within the ring lying more than ``max(3 tol, 0.1 m)`` below
   it (else ``"no_ground"``). ``h(p) = n . p + d`` is
   the height above the ground; points with ``h <= contact_tolerance / 2``
   are ground.
3. **Rock.** Points with ``h > contact_tolerance / 2`` are linked when closer
   than ``link_factor`` times the median point spacing; the connected part
   that reaches highest (of those with at least 5 % of the points) is the
   standing body. If it floats more than ``max_base_gap`` above the ground,
   the points under it form a separate pedestal whose top is the seat. Its horizontal width profile (square root of the
   convex-hull area of thin z slices) is searched for a *neck*: an inner slice
   narrower than ``neck_ratio`` times the widest slice both below and above
   it. Where there is one, the body is a balanced rock on a pedestal, cut by
   the horizontal plane through the neck; otherwise the rock rests on the
   ground.
4. **Basal contact.** The rock points less than ``contact_tolerance`` above
   the contact plane (the ground, or the neck plane), or, where the lowest
   rock point is a little higher, within ``contact_tolerance / 2`` of that
   lowest point: seen from above, their convex hull is the contact outline.
   A rock whose lowest point is more than ``max_base_gap`` above the contact
   band has no visible base.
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


@dataclass(frozen=True)
class Segmentation:
    """Labels of one PBR cloud and its basal contact.

    ``status`` is ``"ok"`` or the reason there is no contact (``"too_sparse"``,
    ``"no_ground"``, ``"no_base"``), with ``reason`` in words. Masks index the
    input points. ``contact_z`` is the z (m) of the contact plane at the
    axis: the ground under the rock, or the neck plane on a pedestal.
    """

    status: str
    reason: str
    axis_xy: FloatArray
    spacing: float
    ground: GroundPlane | None = None
    ground_mask: BoolArray | None = None
    rock_mask: BoolArray | None = None
    pedestal_mask: BoolArray | None = None
    contact_mask: BoolArray | None = None
    contact_z: float = float("nan")
    on_pedestal: bool = False
    contact_xy: FloatArray | None = None
    seat: GroundPlane | None = None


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
                     max_slope_deg: float = 30.0, iterations: int = 256) -> GroundPlane | None:
    """RANSAC plane through ``candidates`` (N, 3), refined by least squares on its inliers.

    Each trial plane goes through three random candidates; planes steeper
    than ``max_slope_deg`` are discarded (a rock face is not ground); the
    plane with most points within ``tolerance`` (m) wins and is refitted as
    the SVD plane of its inliers, twice. ``None`` when no plane has at least
    three inliers.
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
    counts = (np.abs(pts @ normal.T + offset) <= tolerance).sum(axis=0)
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


def largest_component(points: FloatArray, link: float) -> BoolArray:
    """Mask of the largest set of ``points`` joined by links shorter than ``link`` (m)."""
    n = len(points)
    if n == 0:
        return np.zeros(0, dtype=bool)
    pairs = cKDTree(points).query_pairs(link, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return np.asarray(labels == np.argmax(np.bincount(labels)))


def top_component(points: FloatArray, heights: FloatArray, link: float, min_size: int) -> BoolArray:
    """Mask of the connected part (links shorter than ``link``) that reaches highest.

    Parts smaller than ``min_size`` points (stray points, twigs) are passed
    over unless nothing is larger. A balanced rock is the top of its stack,
    whether or not the reconstruction joined it to its pedestal.
    """
    n = len(points)
    if n == 0:
        return np.zeros(0, dtype=bool)
    pairs = cKDTree(points).query_pairs(link, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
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


class Segmenter:
    """Split a PBR cloud into ground, pedestal, balanced rock and basal contact.

    Parameters
    ----------
    contact_tolerance : float
        Width (m) of the ground's inlier band and of the contact band.
    ground_radius : float
        Width (m) of the ring around the rock in which the ground is fitted.
    neck_ratio : float
        A slice narrower than this fraction of the widest slices above and
        below it is a neck (rock on a pedestal).
    min_points : int
        Clouds with fewer points are too sparse to analyse.
    max_base_gap : float
        The rock's lowest point may be at most this (m) above the top of the
        ground band; higher means the base was not seen.
    link_factor : float
        Points closer than ``link_factor * spacing`` belong to one body.
    extrapolate : bool
        Move the contact points down the rock's flanks to the contact plane
        (:func:`extrapolate_contact`) instead of taking them where they are.
    """

    def __init__(self, contact_tolerance: float = 0.03, ground_radius: float = 1.0,
                 neck_ratio: float = 0.75, min_points: int = 200, max_base_gap: float = 0.10,
                 link_factor: float = 3.0, extrapolate: bool = True) -> None:
        self.extrapolate = extrapolate
        self.tol = contact_tolerance
        self.ground_radius = ground_radius
        self.neck_ratio = neck_ratio
        self.min_points = min_points
        self.max_base_gap = max_base_gap
        self.link_factor = link_factor

    def step(self, points: FloatArray, rng: np.random.Generator,
             axis_xy: FloatArray | None = None) -> Segmentation:
        """Segment ``points`` (N, 3) m, world ENU; ``rng`` drives RANSAC."""
        pts = np.asarray(points, dtype=float)
        pts = pts[np.isfinite(pts).all(axis=1)]
        nan_xy = np.full(2, np.nan)
        if len(pts) < self.min_points:
            return Segmentation("too_sparse", f"{len(pts)} points, fewer than {self.min_points}", nan_xy, float("nan"))
        spacing = point_spacing(pts)
        half = 0.5 * self.tol
        # A first, rough plane through everything: the terrain usually dominates
        # the cloud, and heights above it find the rock even on a slope.
        rough = fit_ground_plane(pts, max(3.0 * self.tol, 0.1), rng)
        h0 = rough.height(pts) if rough is not None else pts[:, 2] - pts[:, 2].min()
        high = h0 >= 0.5 * h0.max()
        axis = np.asarray(axis_xy, dtype=float)[:2] if axis_xy is not None else pts[high, :2].mean(axis=0)
        radial = np.linalg.norm(pts[:, :2] - axis, axis=1)
        standing = np.flatnonzero(h0 >= max(0.25 * h0.max(), 3.0 * self.tol))
        if len(standing) == 0:
            standing = np.flatnonzero(high)
        # The standing body is one connected part; high terrain up a slope is another.
        standing = standing[largest_component(pts[standing], self.link_factor * spacing)]
        r_rock = float(radial[standing].max())
        ring = (radial >= r_rock) & (radial <= r_rock + self.ground_radius)
        if ring.sum() < 30:
            ring = radial <= r_rock + self.ground_radius
        ground = fit_ground_plane(pts[ring], half, rng)
        if ground is None or ground.n_inliers < 30:
            return Segmentation("no_ground", "no ground plane found around the rock "
                                f"(ring {r_rock:.2f}..{r_rock + self.ground_radius:.2f} m from the axis)",
                                axis, spacing, ground)
        h = ground.height(pts)
        ground_mask = h <= half
        # The rock stands on the ground: little of what is near may lie well below it.
        near = radial <= r_rock + self.ground_radius
        below = float(np.mean(h[near] < -max(3.0 * self.tol, 0.1)))
        if below > 0.1:
            return Segmentation("no_ground", f"the best ground plane near the rock has {100 * below:.0f} % of the "
                                "points well below it: no ground surface around the rock", axis, spacing, ground)
        # The ground must be a surface around the rock, not a band of its own sides.
        outside = (np.abs(h) <= half) & (radial > r_rock + max(3.0 * spacing, 2.0 * self.tol))
        sectors = np.unique(np.floor((np.arctan2(*(pts[outside, :2] - axis).T[::-1]) + np.pi) / (np.pi / 6)))
        if outside.sum() < 30 or len(sectors) < 4:
            return Segmentation("no_ground", f"no ground surface around the rock ({int(outside.sum())} ground "
                                f"points beyond {r_rock:.2f} m from the axis, {len(sectors)} of 12 sectors)",
                                axis, spacing, ground)
        above_idx = np.flatnonzero(~ground_mask)
        if len(above_idx) < self.min_points // 4:
            return Segmentation("too_sparse", f"only {len(above_idx)} points stand above the ground",
                                axis, spacing, ground, ground_mask)
        body = above_idx[top_component(pts[above_idx], h[above_idx], self.link_factor * spacing,
                                       max(self.min_points // 4, len(above_idx) // 20))]
        body_pts = pts[body]
        height = float(body_pts[:, 2].max() - body_pts[:, 2].min())
        slice_h = max(2.0 * spacing, height / 40.0)
        centres, widths = width_profile(body_pts, slice_h)
        neck = find_neck(centres, widths, self.neck_ratio)
        seat = ground if neck is None else self._seat(body_pts, float(centres[neck]), slice_h, rng)
        rock_mask = np.zeros(len(pts), dtype=bool)
        pedestal_mask = np.zeros(len(pts), dtype=bool)
        apart = None
        if neck is None and float(h[body].min()) - self.tol > self.max_base_gap:
            # The body floats: a pedestal under it that the reconstruction did not join to it?
            apart = self._pedestal_below(pts, ~ground_mask, body, slice_h, rng)
            if apart is not None:
                seat, ped_idx = apart
                pedestal_mask[ped_idx] = True
        on_pedestal = neck is not None or apart is not None
        base = seat.height(pts)
        if neck is None:
            rock_mask[body] = True
        else:
            up = body[base[body] > half]
            rock = up[largest_component(pts[up], self.link_factor * spacing)] if len(up) else up
            rock_mask[rock] = True
            pedestal_mask[body] = True
            pedestal_mask[rock] = False
        if rock_mask.sum() < self.min_points // 4:
            return Segmentation("too_sparse", f"only {int(rock_mask.sum())} points on the rock",
                                axis, spacing, ground, ground_mask, rock_mask, pedestal_mask)
        contact_z = float(seat.z_at(pts[rock_mask, :2].mean(axis=0)))
        low = float(base[rock_mask].min())
        if low - self.tol > self.max_base_gap:
            what = "the top of the pedestal under it" if on_pedestal else "the ground"
            return Segmentation("no_base", f"the rock's lowest reconstructed point is {low:.2f} m above {what} "
                                f"(more than {self.max_base_gap:.2f} m over the {self.tol} m contact band): "
                                "its base was not reconstructed", axis, spacing, ground, ground_mask,
                                rock_mask, pedestal_mask, None, contact_z, on_pedestal, None, seat)
        contact_mask = rock_mask & (base <= max(self.tol, low + half))
        n_contact = int(contact_mask.sum())
        if n_contact < 3 or _collinear(pts[contact_mask, :2]):
            return Segmentation("no_base", f"{n_contact} contact points within {self.tol} m: no contact area",
                                axis, spacing, ground, ground_mask, rock_mask, pedestal_mask, contact_mask,
                                contact_z, on_pedestal, None, seat)
        contact_xy = pts[contact_mask, :2]
        if self.extrapolate:
            fit = rock_mask & (base <= max(self.tol, low + half) + 3.0 * self.tol)
            contact_xy = extrapolate_contact(pts[fit, :2], base[fit], contact_xy, base[contact_mask])
        band = ~rock_mask & (np.abs(base) <= half)
        support = pts[pedestal_mask & band, :2] if on_pedestal else None
        contact_xy = clip_to_seat_hole(contact_xy, self._flat_seat(pts, band, contact_xy, seat),
                                       support_xy=support)
        return Segmentation("ok", "", axis, spacing, ground, ground_mask, rock_mask, pedestal_mask,
                            contact_mask, contact_z, on_pedestal, contact_xy, seat)

    @staticmethod
    def _flat_seat(pts: FloatArray, candidates: BoolArray, contact_xy: FloatArray, seat: GroundPlane,
                   k: int = 12, max_tilt_deg: float = 30.0) -> FloatArray:
        """xy of the seat points near the contact whose surface is parallel to the seat.

        A point of the rock's own flank can lie within the seat band (a flank
        leaning in reaches below the band's top inside the contact line); its
        local normal (smallest principal axis of its ``k`` nearest points) is
        tilted, the seat's is not.
        """
        c = contact_xy.mean(axis=0)
        reach = float(np.linalg.norm(contact_xy - c, axis=1).max()) + 0.05
        idx = np.flatnonzero(candidates & (np.linalg.norm(pts[:, :2] - c, axis=1) <= reach))
        if len(idx) == 0:
            return np.zeros((0, 2))
        _, nb = cKDTree(pts).query(pts[idx], k=min(k, len(pts)))
        local = pts[nb] - pts[nb].mean(axis=1, keepdims=True)
        _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))
        normal = vecs[:, :, 0]
        flat = np.abs(normal @ seat.normal) >= np.cos(np.radians(max_tilt_deg))
        return np.asarray(pts[idx[flat], :2])

    def _pedestal_below(self, pts: FloatArray, above: BoolArray, body: NDArray[np.intp], slice_h: float,
                        rng: np.random.Generator) -> tuple[GroundPlane, NDArray[np.intp]] | None:
        """The top plane of a separate pedestal under a floating body, and the pedestal's points.

        The pedestal is the points above the ground, not in the body, under
        the body's footprint and below its lowest point; its top is the
        RANSAC plane of its highest three slices.
        """
        inside = np.zeros(len(pts), dtype=bool)
        inside[body] = True
        centre = pts[body, :2].mean(axis=0)
        reach = float(np.linalg.norm(pts[body, :2] - centre, axis=1).max())
        z_low = float(pts[body, 2].min())
        under = np.flatnonzero(above & ~inside & (pts[:, 2] < z_low)
                               & (np.linalg.norm(pts[:, :2] - centre, axis=1) <= reach))
        if len(under) < 30:
            return None
        top_z = float(pts[under, 2].max())
        top = under[pts[under, 2] >= top_z - 3.0 * slice_h]
        plane = fit_ground_plane(pts[top], 0.5 * self.tol, rng) if len(top) >= 30 else None
        if plane is None or plane.n_inliers < 30:
            plane = GroundPlane(np.array([0.0, 0.0, 1.0]), -top_z, len(top))
        return plane, under

    def _seat(self, body: FloatArray, neck_z: float, slice_h: float, rng: np.random.Generator) -> GroundPlane:
        """The plane the rock sits on at a neck: the pedestal's top where it is seen, else horizontal."""
        near = body[np.abs(body[:, 2] - neck_z) <= 3.0 * slice_h]
        top = fit_ground_plane(near, 0.5 * self.tol, rng) if len(near) >= 30 else None
        if top is not None and top.n_inliers >= 30:
            centre = near[:, :2].mean(axis=0)
            if abs(float(top.z_at(centre)) - neck_z) <= 2.0 * slice_h:
                return top
        return GroundPlane(np.array([0.0, 0.0, 1.0]), -neck_z, 0)


def extrapolate_contact(flank_xy: FloatArray, flank_h: FloatArray, contact_xy: FloatArray,
                        contact_h: FloatArray, sectors: int = 24, max_slope: float = 2.0) -> FloatArray:
    """Contact points moved along the rock's flank down to the contact plane (h = 0).

    The band of contact points lies a little above the plane, and a flank
    that leans out (or in) puts them farther out (or in) than the true
    contact line. Around the centroid ``c`` of the contact points, in each of
    ``sectors`` equal angular sectors, the radial distance of the flank
    points is fitted by least squares as ``r(h) = r0 + k h`` (``k`` clipped to
    ``+-max_slope``; 0 where a sector has fewer than 8 points or no spread in
    ``h``); each contact point at ``(xy, h)`` then moves radially by
    ``-k h``. Heights in metres above the contact plane.
    """
    c = contact_xy.mean(axis=0)
    d = flank_xy - c
    r = np.linalg.norm(d, axis=1)
    s = (np.floor((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi) * sectors).astype(int)) % sectors
    n = np.bincount(s, minlength=sectors).astype(float)
    sh, sr = np.bincount(s, flank_h, sectors), np.bincount(s, r, sectors)
    shh, shr = np.bincount(s, flank_h * flank_h, sectors), np.bincount(s, flank_h * r, sectors)
    with np.errstate(invalid="ignore", divide="ignore"):
        var = shh / n - (sh / n) ** 2
        k = (shr / n - (sh / n) * (sr / n)) / var
    k = np.where((n >= 8) & (var > 1e-8), np.clip(np.nan_to_num(k), -max_slope, max_slope), 0.0)
    dc = contact_xy - c
    rc = np.linalg.norm(dc, axis=1)
    sc = (np.floor((np.arctan2(dc[:, 1], dc[:, 0]) + np.pi) / (2 * np.pi) * sectors).astype(int)) % sectors
    unit = dc / np.maximum(rc, 1e-12)[:, None]
    return np.asarray(contact_xy - (k[sc] * contact_h)[:, None] * unit)


def clip_to_seat_hole(contact_xy: FloatArray, seat_xy: FloatArray, sectors: int = 48,
                      min_seat: int = 3, support_xy: FloatArray | None = None) -> FloatArray:
    """Pull contact points in to where the seat (ground or pedestal top) is seen.

    The rock cannot rest where the surface it stands on is visible. Around the
    centroid ``c`` of the contact points, in each of ``sectors`` angular
    sectors holding at least ``min_seat`` seat points, the hole's radius is the
    distance of the nearest seat point; contact points farther out in that
    sector move radially in to it. A shallow flank, whose band of points
    within the tolerance reaches far beyond the true contact, is cut back to
    the edge of the seen seat; elsewhere nothing changes. On a pedestal,
    ``support_xy`` are the pedestal's points in the seat band: the rock cannot
    rest beyond the pedestal's top either, so in sectors with at least
    ``min_seat`` of them contact points are also pulled in to their farthest.
    """
    if len(seat_xy) == 0 and (support_xy is None or len(support_xy) == 0):
        return contact_xy
    c = contact_xy.mean(axis=0)
    reach = float(np.linalg.norm(contact_xy - c, axis=1).max()) + 0.05
    d = seat_xy - c
    r = np.linalg.norm(d, axis=1)
    keep = r <= reach
    d, r = d[keep], r[keep]
    s = (np.floor((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / (2 * np.pi) * sectors).astype(int)) % sectors
    hole = np.full(sectors, np.inf)
    np.minimum.at(hole, s, r)
    hole[np.bincount(s, minlength=sectors) < min_seat] = np.inf
    if support_xy is not None and len(support_xy):
        ds = support_xy - c
        ss = (np.floor((np.arctan2(ds[:, 1], ds[:, 0]) + np.pi) / (2 * np.pi) * sectors).astype(int)) % sectors
        rim = np.zeros(sectors)
        np.maximum.at(rim, ss, np.linalg.norm(ds, axis=1))
        rim[np.bincount(ss, minlength=sectors) < min_seat] = np.inf
        hole = np.minimum(hole, rim)
    dc = contact_xy - c
    rc = np.linalg.norm(dc, axis=1)
    sc = (np.floor((np.arctan2(dc[:, 1], dc[:, 0]) + np.pi) / (2 * np.pi) * sectors).astype(int)) % sectors
    scale = np.minimum(1.0, hole[sc] / np.maximum(rc, 1e-12))
    return np.asarray(c + dc * scale[:, None])


def _collinear(xy: FloatArray) -> bool:
    try:
        ConvexHull(xy)
    except QhullError:
        return True
    return False
