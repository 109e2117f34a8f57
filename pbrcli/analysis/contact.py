"""The basal contact: the rock's lower flank carried down to its seat, cut back to where the seat is seen.

:func:`flank_contact` extrapolates the flank above the fused wedge (per
bearing, ``R^2(h)`` quadratic in the height) down to the seat plane;
:func:`clip_to_seat_hole` pulls the result in where the seat surface is
visible (seat points of :func:`flat_seat_points`) and to the pedestal's rim.
:func:`extrapolate_contact` and :func:`narrowest_slice` serve the former
band rule (``Segmenter(flank_band=0)``) and the neck above a fused skirt.
Lengths in metres, heights above the seat plane.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError, cKDTree

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def flat_seat_points(pts: FloatArray, candidates: BoolArray, contact_xy: FloatArray, seat_normal: FloatArray,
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
    flat = np.abs(normal @ seat_normal) >= np.cos(np.radians(max_tilt_deg))
    return np.asarray(pts[idx[flat], :2])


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


def narrowest_slice(rock_xy: FloatArray, rock_h: FloatArray, slice_h: float, top: float,
                    min_points: int = 20, drop: float = 0.85) -> float | None:
    """Bottom height (m above the seat) of the rock's narrowest slice near the seat, if it is a neck.

    A fused surface (a TSDF) closes the narrow wedge between a rock's
    underside and its seat a voxel or two above the seat, so the rock's
    lowest slices widen out to the seat's width instead of narrowing to the
    contact. The rock points with ``0 <= h < top`` are cut into slices of
    ``slice_h``; each slice with at least ``min_points`` points has width
    ``sqrt(area of its convex hull)``. When the narrowest such slice is
    narrower than ``drop`` times the lowest one, the slices under it are the
    wedge and its bottom height is returned; otherwise ``None`` (the band at
    the seat is the contact).
    """
    edges = np.arange(0.0, top + 1e-9, slice_h)
    widths, bottoms = [], []
    for lo in edges[:-1]:  # a dozen slices
        m = (rock_h >= lo) & (rock_h < lo + slice_h)
        if m.sum() < min_points:
            continue
        try:
            widths.append(float(np.sqrt(ConvexHull(rock_xy[m]).volume)))
        except QhullError:
            continue
        bottoms.append(float(lo))
    if len(widths) < 2:
        return None
    k = int(np.argmin(widths))
    if k == 0 or widths[k] >= drop * widths[0]:
        return None
    return bottoms[k]


def _hull_centroid(xy: FloatArray) -> FloatArray:
    """Area centroid (m) of the convex hull of ``xy`` (N, 2); the mean point when the hull is flat."""
    try:
        v = xy[ConvexHull(xy).vertices]
    except QhullError:
        return np.asarray(xy.mean(axis=0))
    w = np.roll(v, -1, axis=0)
    cross = v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]
    if abs(cross.sum()) < 1e-12:
        return np.asarray(xy.mean(axis=0))
    return np.asarray(((v + w) * cross[:, None]).sum(axis=0) / (3.0 * cross.sum()))


def radial_function(xy: FloatArray, centre: FloatArray, bearings: FloatArray) -> FloatArray:
    """Distance (m) from ``centre`` to the boundary of the convex hull of ``xy`` along each bearing (rad).

    For a convex polygon holding ``centre``, with outward edge normals
    ``n_e`` and edge points ``v_e``, the ray ``centre + t u`` leaves it at
    ``t = min over edges with n_e . u > 0 of n_e . (v_e - centre) / (n_e . u)``.
    NaN for every bearing when the hull is flat or does not hold ``centre``.
    """
    try:
        hull = ConvexHull(xy)
    except QhullError:
        return np.full(len(bearings), np.nan)
    n, off = hull.equations[:, :2], hull.equations[:, 2]  # n . p + off <= 0 inside
    inside = -(n @ centre + off)  # n . (v - centre) for a point v on each edge
    if (inside <= 0).any():
        return np.full(len(bearings), np.nan)
    u = np.stack([np.cos(bearings), np.sin(bearings)], axis=1)
    nu = n @ u.T  # (edges, bearings)
    with np.errstate(divide="ignore"):
        t = np.where(nu > 1e-12, inside[:, None] / np.where(nu > 1e-12, nu, 1.0), np.inf)
    return np.asarray(t.min(axis=0))


def flank_contact(flank_xy: FloatArray, flank_h: FloatArray, lo: float, hi: float, spacing: float,
                  n_bearings: int = 48, slice_h: float = 0.01, min_slices: int = 5,
                  max_gap: float = 0.03, max_slope: float = 2.0, reach: float = 1.0 / 3.0) -> FloatArray:
    """The contact outline's points: the rock's lower flank extrapolated down to the seat (h = 0).

    A fused surface (TSDF) merges the rock's underside with its seat where
    the gap between them is a voxel or two, and a round-bottomed rock's
    section grows fast just above its contact, so the points near the seat
    say little about where the rock touches it. The flank above, between
    heights ``lo`` and ``hi`` (m above the seat plane), does. It is cut into
    slices of ``slice_h``; around the area centroid ``c`` of the lowest
    slice (seen from above), the radial function ``R_j(theta)`` of each
    slice's convex hull (:func:`radial_function`) is taken at
    ``n_bearings`` equal bearings, and for each bearing the squared radius
    is fitted over the slice heights ``h_j`` by least squares,

        R^2(h) = a + b h + c2 h^2,

    refitted once without the slices whose residual exceeds three scaled
    MADs (a stray point, a ghost layer widening one slice). The contact point
    on that bearing is at ``R0 = sqrt(a)`` from ``c``. The model is exact for
    planar faces (vertical or inclined: ``R`` linear in ``h``) and for a
    quadric of revolution about the vertical through ``c`` (sphere,
    spheroid, cone, cylinder; a round bottom's ``R ~ sqrt(h)`` included).
    A slice's radius on a bearing counts only where a flank point lies
    within ``max_gap`` of the hull there (an unseen side is spanned by a
    hull chord, not seen); a bearing needs ``min_slices`` such slices,
    reaching down to the window's lowest third (no long extrapolation from
    its top). ``a <= 0`` (the flank closes above the seat) gives no point;
    below the window a flank leaning out may widen by at most ``max_slope``
    times ``lo``, and one leaning in may narrow by at most ``max_slope``
    times the height of the bearing's lowest seen slice (``R0 >= R_j0 -
    max_slope h_j0``). Returns the contact points (K, 2) m, K <=
    ``n_bearings``; ``spacing`` (m) is the cloud's point spacing.
    """
    xy = np.asarray(flank_xy, dtype=float)
    h = np.asarray(flank_h, dtype=float)
    m = (h >= lo) & (h < hi)
    xy, h = xy[m], h[m]
    step = max(slice_h, spacing)
    n_slices = max(1, int(round((hi - lo) / step)))
    which = np.minimum(((h - lo) / step).astype(int), n_slices - 1)
    if len(xy) < 3:
        return np.zeros((0, 2))
    c = _hull_centroid(xy[which == which.min()])
    bearings: FloatArray = np.arange(n_bearings, dtype=float) * (2.0 * np.pi / n_bearings)
    u = np.stack([np.cos(bearings), np.sin(bearings)], axis=1)
    heights = lo + (np.arange(n_slices) + 0.5) * step
    radius = np.full((n_slices, n_bearings), np.nan)
    for j in range(n_slices):  # ten slices of a few hundred points each
        sl = xy[which == j]
        if len(sl) < 6:
            continue
        rj = radial_function(sl, c, bearings)
        hit = c + rj[:, None] * u
        ok = np.isfinite(rj)
        if ok.any():
            gap, _ = cKDTree(sl).query(hit[ok], k=1)
            rj[np.flatnonzero(ok)[gap > max(max_gap, 2.0 * spacing)]] = np.nan
        radius[j] = rj
    out = []
    design_all = np.column_stack([np.ones(n_slices), heights, heights * heights])
    for k in range(n_bearings):
        ok = np.isfinite(radius[:, k])
        if ok.sum() < min_slices or heights[ok].min() > lo + reach * (hi - lo):
            continue
        design, r2 = design_all[ok], radius[ok, k] ** 2
        coef = np.linalg.lstsq(design, r2, rcond=None)[0]
        res = r2 - design @ coef
        mad = 1.4826 * float(np.median(np.abs(res - np.median(res))))
        keep = np.abs(res) <= 3.0 * mad if mad > 0 else np.ones(len(r2), dtype=bool)
        if keep.sum() >= min_slices and not keep.all():
            coef = np.linalg.lstsq(design[keep], r2[keep], rcond=None)[0]
        a = float(coef[0])
        if a <= 0.0:
            continue
        r_lo = float(np.sqrt(max(float(coef @ np.array([1.0, lo, lo * lo])), 0.0)))
        # Below the window the flank may lean out, or in, by at most max_slope per metre of
        # height: out from the fit at lo, in from the lowest slice seen (a noisy bearing's fit
        # curving in fast put PBR 4's closed-loop contact at half its area, alpha 3 deg low).
        j0 = int(np.flatnonzero(ok)[0])
        r0 = min(np.sqrt(a), r_lo + max_slope * lo)
        r0 = max(r0, float(radius[j0, k]) - max_slope * float(heights[j0]))
        out.append(c + r0 * u[k])
    return np.asarray(out, dtype=float).reshape(-1, 2)
