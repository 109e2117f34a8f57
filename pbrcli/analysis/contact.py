"""The basal contact refined: down the rock's flanks, and cut back to where the seat is seen.

The contact band (rock points a little above the seat) is moved to the seat
plane along the flank (:func:`extrapolate_contact`) and pulled in where the
seat surface is visible (:func:`clip_to_seat_hole`, with the seat points of
:func:`flat_seat_points`). Lengths in metres, heights above the seat plane.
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
