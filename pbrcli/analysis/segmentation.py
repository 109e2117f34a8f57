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
   lowest point. A rock whose lowest point is more than ``max_base_gap``
   above the contact band has no visible base. The contact outline is not
   the band (a fused reconstruction closes the thin wedge under the rock
   there) but the rock's flank from ``tol / 2`` (or the neck over a fused
   skirt) to ``tol / 2 + flank_band`` carried down to the seat
   (:func:`~pbrcli.analysis.contact.flank_contact`), cut back where the seat
   is seen (:func:`~pbrcli.analysis.contact.clip_to_seat_hole`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError, cKDTree

from pbrcli.analysis.contact import (
    clip_to_seat_hole,
    extrapolate_contact,
    flank_contact,
    flat_seat_points,
    narrowest_slice,
)
from pbrcli.analysis.ground import (
    GroundPlane,
    find_neck,
    fit_ground_plane,
    largest_component,
    lower_envelope,
    point_spacing,
    top_component,
    width_profile,
)

__all__ = ["GroundPlane", "Segmentation", "Segmenter", "find_neck", "fit_ground_plane", "largest_component",
           "point_spacing", "top_component", "width_profile", "extrapolate_contact", "clip_to_seat_hole"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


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
    wedge_band : float
        Height (m) above the seat searched for a neck over a fused wedge
        (:func:`narrowest_slice`); 0 turns the search off.
    flank_band : float
        Height (m) of the flank window carried down to the seat
        (:func:`flank_contact`); 0 takes the band as the contact (the former
        rule, moved down the flank when ``extrapolate``).
    seat_clip : bool
        Cut the contact back to where the seat is seen (always to the
        pedestal's rim).
    """

    def __init__(self, contact_tolerance: float = 0.03, ground_radius: float = 1.0,
                 neck_ratio: float = 0.75, min_points: int = 200, max_base_gap: float = 0.10,
                 link_factor: float = 3.0, extrapolate: bool = True, wedge_band: float = 0.15,
                 flank_band: float = 0.10, seat_clip: bool = True) -> None:
        self.flank_band = flank_band
        self.seat_clip = seat_clip
        self.extrapolate = extrapolate
        self.wedge_band = wedge_band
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
        ground, why = self._ring_ground(pts, radial, r_rock, spacing, axis, rng)
        if ground is None:
            # The crop may hold no terrain ring beyond the standing body (a wide pedestal,
            # terrain rising into the body on a slope): take the terrain wherever it is seen.
            ground = self._envelope_ground(pts, axis, rng)
        if ground is None:
            return Segmentation("no_ground", why, axis, spacing, None)
        h = ground.height(pts)
        ground_mask = h <= half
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
        neck_h = None
        if self.wedge_band > 0:
            neck_h = narrowest_slice(pts[rock_mask, :2], base[rock_mask], max(spacing, self.tol / 3.0),
                                     self.wedge_band)
        if neck_h is not None:
            # The band at the seat is a fused wedge: the contact is the rock's neck above it,
            # carried down the flank to the seat.
            contact_mask = rock_mask & (base >= neck_h) & (base < neck_h + max(spacing, self.tol / 3.0))
        band = ~rock_mask & (np.abs(base) <= half)
        support = pts[pedestal_mask & band, :2] if on_pedestal else None
        if self.flank_band > 0:
            # The contact is where the flank above the fused wedge, carried down, meets the seat.
            # An unseen lowest few cm (within max_base_gap) are bridged by the same extrapolation.
            lo = max(half, low) if neck_h is None else max(half, neck_h)
            contact_xy = flank_contact(pts[rock_mask, :2], base[rock_mask], lo, lo + self.flank_band, spacing)
            if len(contact_xy) < 3 or _collinear(contact_xy):
                return Segmentation("no_base", f"the rock's flank from {lo:.3f} to {lo + self.flank_band:.3f} m "
                                    f"above its seat is seen on {len(contact_xy)} of 48 bearings: too few to "
                                    "carry it down to the contact", axis, spacing, ground, ground_mask, rock_mask,
                                    pedestal_mask, contact_mask, contact_z, on_pedestal, None, seat)
            if self.seat_clip:
                contact_xy = clip_to_seat_hole(contact_xy, flat_seat_points(pts, band, contact_xy, seat.normal),
                                               support_xy=support)
            elif support is not None:
                contact_xy = clip_to_seat_hole(contact_xy, np.zeros((0, 2)), support_xy=support)
        else:
            contact_xy = pts[contact_mask, :2]
            if self.extrapolate:
                lo_fit = 0.0 if neck_h is None else neck_h
                fit = rock_mask & (base >= lo_fit) & (base <= max(self.tol, low + half, lo_fit) + 3.0 * self.tol)
                contact_xy = extrapolate_contact(pts[fit, :2], base[fit], contact_xy, base[contact_mask])
            contact_xy = clip_to_seat_hole(contact_xy, flat_seat_points(pts, band, contact_xy, seat.normal),
                                           support_xy=support)
        return Segmentation("ok", "", axis, spacing, ground, ground_mask, rock_mask, pedestal_mask,
                            contact_mask, contact_z, on_pedestal, contact_xy, seat)

    def _ring_ground(self, pts: FloatArray, radial: FloatArray, r_rock: float, spacing: float,
                     axis: FloatArray, rng: np.random.Generator) -> tuple[GroundPlane | None, str]:
        """The ground plane in the ring ``r_rock .. r_rock + ground_radius`` around the axis, or why none."""
        half = 0.5 * self.tol
        ring = (radial >= r_rock) & (radial <= r_rock + self.ground_radius)
        if ring.sum() < 30:
            ring = radial <= r_rock + self.ground_radius
        ground = fit_ground_plane(pts[ring], half, rng)
        if ground is None or ground.n_inliers < 30:
            return None, ("no ground plane found around the rock "
                          f"(ring {r_rock:.2f}..{r_rock + self.ground_radius:.2f} m from the axis)")
        h = ground.height(pts)
        # The rock stands on the ground: little of what is near may lie well below it.
        near = radial <= r_rock + self.ground_radius
        below = float(np.mean(h[near] < -max(3.0 * self.tol, 0.1)))
        if below > 0.1:
            return None, (f"the best ground plane near the rock has {100 * below:.0f} % of the "
                          "points well below it: no ground surface around the rock")
        # The ground must be a surface around the rock, not a band of its own sides.
        outside = (np.abs(h) <= half) & (radial > r_rock + max(3.0 * spacing, 2.0 * self.tol))
        n_sectors = _sectors(pts[outside, :2], axis)
        if outside.sum() < 30 or n_sectors < 4:
            return None, (f"no ground surface around the rock ({int(outside.sum())} ground "
                          f"points beyond {r_rock:.2f} m from the axis, {n_sectors} of 12 sectors)")
        return ground, ""

    def _envelope_ground(self, pts: FloatArray, axis: FloatArray, rng: np.random.Generator) -> GroundPlane | None:
        """The ground as the lowest surface of the whole cloud, seen from above.

        RANSAC (band ``tol / 2``) over the lower envelope (lowest point per
        5 cm column, :func:`lower_envelope`), refusing planes with more than
        5 % of the envelope more than ``max(3 tol, 0.1 m)`` below them (a
        pedestal's skirt or a terrace is not the ground). It must surround the
        rock: at least 30 inlier columns more than 0.1 m from any column whose
        lowest point is more than ``max(3 tol, 0.1 m)`` above the plane (not
        the foot of a wall cropped above the ground) in at least 4 of 12
        sectors of 30 degrees around the axis. A knob under the rock is thereby part of the body
        (the rock on top of it is found at the neck), not the ground.
        """
        env = lower_envelope(pts, 0.05)
        if len(env) < 30:
            return None
        ground = fit_ground_plane(pts[env], 0.5 * self.tol, rng, max_below=0.05,
                                  below_margin=max(3.0 * self.tol, 0.1))
        if ground is None or ground.n_inliers < 30:
            return None
        h = ground.height(pts[env])
        # Ground away from any raised column: the lowest points of a wall cropped above its
        # foot fit a plane too, but only right beside the columns the wall rises in.
        raised = pts[env[h > max(3.0 * self.tol, 0.1)], :2]
        on = env[np.abs(h) <= 0.5 * self.tol]
        if len(raised):
            far, _ = cKDTree(raised).query(pts[on, :2], k=1)
            on = on[far > 0.1]
        if len(on) < 30 or _sectors(pts[on, :2], axis) < 4:
            return None
        return ground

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


def _sectors(xy: FloatArray, axis: FloatArray) -> int:
    """How many of 12 sectors of 30 degrees around ``axis`` hold at least one of the points ``xy``."""
    if len(xy) == 0:
        return 0
    return len(np.unique(np.floor((np.arctan2(*(xy - axis).T[::-1]) + np.pi) / (np.pi / 6))))


def _collinear(xy: FloatArray) -> bool:
    try:
        ConvexHull(xy)
    except QhullError:
        return True
    return False
