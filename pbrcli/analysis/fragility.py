"""Fragility of one PBR from its cloud: the numbers a geologist computes by hand.

Pipeline (each step documented in its module, the maths in docs/fragility.md):
:class:`~pbrcli.analysis.segmentation.Segmenter` (ground, rock, basal
contact) -> :func:`~pbrcli.analysis.solid.close_underside` ->
:class:`~pbrcli.analysis.solid.SolidBuilder` (watertight surface, volume,
centre of mass, principal axes) -> :func:`~pbrcli.analysis.tipping.min_tipping_angle`.

With ``c`` the centre of mass and ``z0`` the contact plane under it, for each
edge ``e`` of the contact outline seen from above::

    alpha_e = atan(d_e / (c_z - z0)),   alpha = min_e alpha_e,   a_topple = g tan(alpha)

where ``d_e`` is the horizontal distance from the plumb point of ``c`` to
the edge. The height-to-width ratio is the extent along the principal axis
nearest vertical over the smaller of the two other extents. The error bar
repeats the segmentation at half and double the contact tolerance (keeping
the centre of mass, which barely depends on it) and reports alpha for each.
A result that could not be computed has a ``status`` other than ``"ok"``, a
``reason``, and ``None`` for every number: never a made-up alpha.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from pbrcli.analysis.segmentation import Segmentation, Segmenter
from pbrcli.analysis.solid import Solid, SolidBuilder, close_underside
from pbrcli.analysis.tipping import G, alpha_by_direction, contact_outline, min_tipping_angle

FloatArray = NDArray[np.float64]

LABEL_OTHER, LABEL_GROUND, LABEL_PEDESTAL, LABEL_ROCK, LABEL_CONTACT = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class FragilityResult:
    """The fragility of one PBR; angles in radians, lengths m, mass kg, acceleration m/s^2.

    ``status`` is ``"ok"`` or why not (``"too_sparse"``, ``"no_ground"``,
    ``"no_base"``, ``"no_volume"``, ``"partial_contact"``: the centre of mass's plumb
    point falls outside the contact seen, which a standing rock's cannot);
    ``reason`` says it in words. ``labels``
    (N,) int8 classifies the finite input points (0 other, 1 ground,
    2 pedestal, 3 rock, 4 contact) and ``points`` are those points.
    ``direction`` is where the rock tips to (rad from east, counter-clockwise).
    ``alpha_half_tolerance`` / ``alpha_double_tolerance`` are alpha with the
    contact tolerance halved and doubled (None where that segmentation fails or
    its contact does not hold the centre of mass's plumb point).
    """

    status: str
    reason: str
    contact_tolerance: float
    density: float
    n_points: int
    points: FloatArray
    labels: NDArray[np.int8]
    n_rock_points: int = 0
    n_contact_points: int = 0
    on_pedestal: bool = False
    ground_slope_deg: float | None = None
    contact_z: float | None = None
    contact_outline: FloatArray | None = None
    contact_area: float | None = None
    surface_method: str | None = None
    surface_note: str = ""
    volume: float | None = None
    mass: float | None = None
    centre_of_mass: FloatArray | None = None
    com_height: float | None = None
    height: float | None = None
    width_max: float | None = None
    width_min: float | None = None
    height_to_width: float | None = None
    principal_axes: FloatArray | None = None
    alpha: float | None = None
    direction: float | None = None
    plumb_inside: bool | None = None
    theta: FloatArray | None = None
    alpha_theta: FloatArray | None = None
    alpha_half_tolerance: float | None = None
    alpha_double_tolerance: float | None = None

    @property
    def ok(self) -> bool:
        """True when every number was computed."""
        return self.status == "ok"

    @property
    def alpha_deg(self) -> float | None:
        """Minimum tipping angle in degrees."""
        return None if self.alpha is None else float(np.degrees(self.alpha))

    @property
    def toppling_acceleration(self) -> float | None:
        """Quasi-static toppling acceleration ``g tan(alpha)``, m/s^2."""
        return None if self.alpha is None else float(G * np.tan(self.alpha))

    @property
    def toppling_acceleration_g(self) -> float | None:
        """Toppling acceleration in units of g (= tan(alpha))."""
        return None if self.alpha is None else float(np.tan(self.alpha))


def _labels(seg: Segmentation, n: int) -> NDArray[np.int8]:
    lab = np.zeros(n, dtype=np.int8)
    for mask, value in ((seg.ground_mask, LABEL_GROUND), (seg.pedestal_mask, LABEL_PEDESTAL),
                        (seg.rock_mask, LABEL_ROCK), (seg.contact_mask, LABEL_CONTACT)):
        if mask is not None:
            lab[mask] = value
    return lab


def _contact_xy(seg: Segmentation, pts: FloatArray) -> FloatArray:
    if seg.contact_xy is not None:
        return seg.contact_xy
    assert seg.contact_mask is not None
    return np.asarray(pts[seg.contact_mask, :2])


def unseen_arc_deg(contact_xy: FloatArray, centre_xy: FloatArray) -> float:
    """The widest arc (deg) round ``centre_xy`` holding no contact point: 360 minus the arc the contact is seen on.

    Bearings ``atan2(y - cy, x - cx)`` of the contact points, sorted; the
    largest difference between neighbours (the last to the first plus 360
    deg included). A contact seen all round leaves a few degrees (48 bearings:
    7.5); a contact seen from one side leaves 180 or more.
    """
    d = np.asarray(contact_xy, dtype=float) - np.asarray(centre_xy, dtype=float)[:2]
    if len(d) == 0:
        return 360.0
    a = np.sort(np.arctan2(d[:, 1], d[:, 0]))
    gaps = np.diff(np.concatenate([a, a[:1] + 2.0 * np.pi]))
    return float(np.degrees(gaps.max()))


def _contact_plane_z(seg: Segmentation, xy: FloatArray) -> float:
    if seg.seat is not None:
        return float(seg.seat.z_at(xy))
    return float(seg.contact_z)


class FragilityAnalyzer:
    """Whole per-PBR analysis: segmentation, solid, tipping angle and its error bar.

    Parameters mirror ``Config.analysis``: ``contact_tolerance`` (m),
    ``density`` (kg/m^3), ``ground_radius`` (m); ``surface`` is the meshing
    method (``"poisson"`` with convex-hull fallback, or ``"convex_hull"``).
    """

    def __init__(self, contact_tolerance: float = 0.03, density: float = 2700.0,
                 ground_radius: float = 1.0, surface: str = "poisson", neck_ratio: float = 0.75,
                 min_points: int = 200, n_directions: int = 72, max_base_gap: float = 0.10,
                 max_unseen_deg: float = 90.0) -> None:
        self.tol = contact_tolerance
        self.density = density
        self.ground_radius = ground_radius
        self.neck_ratio = neck_ratio
        self.min_points = min_points
        self.n_directions = n_directions
        self.max_base_gap = max_base_gap
        self.max_unseen_deg = max_unseen_deg
        self.builder = SolidBuilder(surface)

    def _segmenter(self, tol: float) -> Segmenter:
        return Segmenter(tol, self.ground_radius, self.neck_ratio, self.min_points, self.max_base_gap)

    def _alpha_at(self, pts: FloatArray, tol: float, com: FloatArray, rng: np.random.Generator,
                  axis_xy: FloatArray | None) -> float | None:
        seg = self._segmenter(tol).step(pts, rng, axis_xy)
        if seg.status != "ok" or seg.contact_mask is None:
            return None
        z0 = _contact_plane_z(seg, com[:2])
        if com[2] <= z0:
            return None
        contact_xy = _contact_xy(seg, pts)
        try:
            tip = min_tipping_angle(contact_xy, com, z0)
        except ValueError:
            return None
        # A plumb point outside the contact found, or a contact seen on too small an arc, is a
        # contact seen in part (as for the main result): its alpha would be made up, not an error bar.
        seen = tip.plumb_inside and unseen_arc_deg(contact_xy, com[:2]) <= self.max_unseen_deg
        return tip.alpha if seen else None

    def step(self, points: FloatArray, rng: np.random.Generator,
             axis_xy: FloatArray | None = None) -> FragilityResult:
        """Analyse one PBR cloud ``points`` (N, 3) m, world ENU, z up, with terrain around it."""
        pts = np.asarray(points, dtype=float)
        pts = pts[np.isfinite(pts).all(axis=1)]
        rng_main, rng_half, rng_double = rng.spawn(3)
        seg = self._segmenter(self.tol).step(pts, rng_main, axis_xy)
        labels = _labels(seg, len(pts))
        base = FragilityResult(
            seg.status, seg.reason, contact_tolerance=self.tol, density=self.density, n_points=len(pts),
            points=pts, labels=labels, on_pedestal=seg.on_pedestal,
            ground_slope_deg=None if seg.ground is None else seg.ground.slope_deg)
        if seg.status != "ok" or seg.rock_mask is None or seg.contact_mask is None:
            return base
        rock, contact_xy = pts[seg.rock_mask], _contact_xy(seg, pts)
        outline = contact_outline(contact_xy)
        z_floor = _contact_plane_z(seg, outline.mean(axis=0))
        try:
            solid: Solid = self.builder.step(close_underside(rock, outline, z_floor, seg.spacing), seg.spacing)
        except ValueError as exc:
            return replace(base, status="no_volume", reason=str(exc))
        com = solid.centre_of_mass
        z0 = _contact_plane_z(seg, com[:2])
        if com[2] <= z0:
            return replace(base, status="no_volume", reason="the centre of mass is not above the contact")
        tip = min_tipping_angle(contact_xy, com, z0)
        if not tip.plumb_inside:
            # A rock that stands has its centre of mass plumb over its contact: a plumb point
            # outside the seen contact means the contact was seen only in part (one flank), and
            # its alpha of 0 would be made up.
            return replace(base, status="partial_contact", reason=(
                f"the centre of mass's plumb point lies outside the reconstructed contact "
                f"({len(contact_xy)} points): a standing rock's lies inside its contact, so the contact "
                f"was reconstructed only in part"))
        unseen = unseen_arc_deg(contact_xy, com[:2])
        if unseen > self.max_unseen_deg:
            # Where the flank near the seat was not seen, the outline is a hull chord across the
            # unseen side, and the smallest alpha is that chord's: a number made up by the gap.
            return replace(base, status="partial_contact", reason=(
                f"the contact was seen round only {360.0 - unseen:.0f} deg of the centre of mass's plumb "
                f"point ({len(contact_xy)} points; {unseen:.0f} deg unseen, more than {self.max_unseen_deg:g}): "
                f"the alpha across the unseen side would be made up"))
        theta, alpha_theta = alpha_by_direction(tip, com, z0, self.n_directions)
        x, y = outline[:, 0], outline[:, 1]
        area = 0.5 * float(np.abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
        height, w_max, w_min = (float(e) for e in solid.extents)
        return replace(
            base,
            n_rock_points=int(seg.rock_mask.sum()), n_contact_points=len(contact_xy),
            contact_z=z0, contact_outline=outline, contact_area=area,
            surface_method=solid.method, surface_note=solid.note,
            volume=solid.volume, mass=solid.volume * self.density, centre_of_mass=com,
            com_height=float(com[2] - z0), height=height, width_max=w_max, width_min=w_min,
            height_to_width=height / w_min if w_min > 0 else None, principal_axes=solid.axes,
            alpha=tip.alpha, direction=tip.direction, plumb_inside=tip.plumb_inside,
            theta=theta, alpha_theta=alpha_theta,
            alpha_half_tolerance=self._alpha_at(pts, 0.5 * self.tol, com, rng_half, axis_xy),
            alpha_double_tolerance=self._alpha_at(pts, 2.0 * self.tol, com, rng_double, axis_xy),
        )
