"""The search path: a boustrophedon (lawn-mower) over a survey region.

Lines run along a heading at a fixed altitude, ``spacing`` metres apart, and
are flown in alternate directions. The spacing comes from the camera's ground
footprint and the requested side overlap (:func:`footprint_spacing`).

Choices where method.md is silent (docs/planning.md):

- The first and last lines lie half a spacing inside the region, so that the
  footprints reach its edges.
- A line that crosses a concave region more than once is flown from its first
  entry to its last exit: the gap costs a little flight but no extra turn.
- Without a heading, lines follow the region's longest edge, which usually
  gives the fewest turns.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbrcli.geometry.camera import CameraModel
from pbrcli.planning.errors import PlanError

FloatArray = NDArray[np.float64]


def check_polygon(region: ArrayLike) -> FloatArray:
    """Validate a survey region: a simple polygon of at least 3 distinct vertices, (K, 2) metres.

    A closing vertex equal to the first is dropped. Raises :class:`PlanError`
    when the polygon has fewer than 3 vertices, zero area, non-finite
    coordinates, or two edges that cross (not simple).
    """
    poly = np.asarray(region, dtype=float)
    if poly.ndim != 2 or poly.shape[1] != 2:
        raise PlanError(f"a region polygon must be (K, 2) x, y points, got shape {poly.shape}")
    if len(poly) >= 2 and np.allclose(poly[0], poly[-1]):
        poly = poly[:-1]
    if len(poly) < 3:
        raise PlanError(f"a region polygon needs at least 3 points, got {len(poly)}")
    if not np.all(np.isfinite(poly)):
        raise PlanError("a region polygon has non-finite coordinates")
    if abs(polygon_area(poly)) < 1e-9:
        raise PlanError("a region polygon has zero area")
    if not _is_simple(poly):
        raise PlanError("a region polygon is not simple: two of its edges cross")
    return poly


def polygon_area(poly: FloatArray) -> float:
    """Signed area (m^2) by the shoelace formula; positive when counter-clockwise."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _is_simple(poly: FloatArray, block: int = 256) -> bool:
    """True when no two non-adjacent edges intersect (and adjacent ones meet only at their vertex).

    Edges i and j cross properly when each one's end points lie strictly on
    both sides of the other's line (opposite signs of the 2D cross products);
    a vertex lying on a non-adjacent edge (collinear and within it) also makes
    the polygon non-simple. All pairs are tested, ``block`` rows of edges at a
    time so that memory stays O(block * K) for long GIS rings.
    """
    k = len(poly)
    a, b = poly, np.roll(poly, -1, axis=0)
    d = b - a
    eps = 1e-12 * max(1.0, float(np.max(np.abs(poly))) ** 2)

    def cross(u: FloatArray, v: FloatArray) -> FloatArray:
        return np.asarray(u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0])

    j = np.arange(k)
    for start in range(0, k, block):
        i = np.arange(start, min(k, start + block))
        ai, bi, di = a[i][:, None], b[i][:, None], d[i][:, None]
        o1 = cross(di, a[None, :] - ai)  # a_j relative to edge i
        o2 = cross(di, b[None, :] - ai)  # b_j relative to edge i
        p1 = cross(d[None, :], ai - a[None, :])  # a_i relative to edge j
        p2 = cross(d[None, :], bi - a[None, :])  # b_i relative to edge j
        ii, jj = i[:, None], j[None, :]
        adjacent = (ii == jj) | ((ii + 1) % k == jj) | ((jj + 1) % k == ii)
        crossing = (o1 * o2 < 0) & (p1 * p2 < 0)
        touch = ((np.abs(o1) <= eps) & _between(a[None, :], ai, bi)) | (
            (np.abs(o2) <= eps) & _between(b[None, :], ai, bi))
        if np.any((crossing | touch) & ~adjacent):
            return False
    return True


def _between(p: FloatArray, a: FloatArray, b: FloatArray) -> NDArray[np.bool_]:
    """p within the bounding box of segment ab (used for collinear points)."""
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    out: NDArray[np.bool_] = np.all((p >= lo - 1e-12) & (p <= hi + 1e-12), axis=-1)
    return out


def footprint_spacing(camera: CameraModel, altitude: float, depression: float, side_overlap: float) -> float:
    """Lawn-mower line spacing (m) so that neighbouring image footprints overlap by ``side_overlap``.

    The camera looks along the track, ``depression`` rad below the horizon,
    from ``altitude`` m above flat ground. A ground point on the image row at
    normalised coordinate ``y`` has optical depth
    ``z_c = altitude / (sin(depression) + y cos(depression))``; the row's
    ground width across the track is ``2 tan(hfov / 2) z_c``. The width of the
    nearest row (``y = tan(vfov / 2)``, the narrowest) is used, so footprints
    overlap by at least ``side_overlap`` everywhere:
    ``spacing = (1 - side_overlap) * width``.
    """
    if altitude <= 0 or not math.isfinite(altitude):
        raise PlanError(f"survey altitude must be positive, got {altitude}")
    if not 0.0 <= side_overlap < 1.0:
        raise PlanError(f"side overlap must be in [0, 1), got {side_overlap}")
    tan_h = (camera.width / 2.0) / camera.fx
    tan_v = (camera.height / 2.0) / camera.fy
    denom = math.sin(depression) + tan_v * math.cos(depression)
    if denom <= 0:
        raise PlanError("the camera does not see the ground (depression too shallow)")
    width = 2.0 * tan_h * altitude / denom
    return (1.0 - side_overlap) * width


def footprint_depth(camera: CameraModel, altitude: float, depression: float) -> float:
    """Along-track depth (m) of the image's ground footprint from ``altitude`` m over flat ground.

    The camera looks along the track ``depression`` rad below the horizon;
    its nearest row sees the ground at ``altitude / tan(depression + vfov/2)``
    ahead, its farthest row at ``altitude / tan(depression - vfov/2)``. The
    depth is their difference (how far the UAV flies while a ground point
    crosses the image from its top to its bottom row); a camera whose top
    row reaches the horizon has no far edge and raises :class:`PlanError`.
    """
    if altitude <= 0 or not math.isfinite(altitude):
        raise PlanError(f"survey altitude must be positive, got {altitude}")
    half_v = math.atan((camera.height / 2.0) / camera.fy)
    far_angle = depression - half_v
    if far_angle <= 0:
        raise PlanError("the camera's top row sees the horizon: the footprint has no far edge")
    near_angle = min(depression + half_v, math.pi / 2)
    return altitude / math.tan(far_angle) - altitude / math.tan(near_angle)


def longest_edge_heading(poly: FloatArray) -> float:
    """Heading (rad, ENU: 0 = east, counter-clockwise) of the polygon's longest edge."""
    d = np.roll(poly, -1, axis=0) - poly
    i = int(np.argmax(np.hypot(d[:, 0], d[:, 1])))
    return float(math.atan2(d[i, 1], d[i, 0]))


def lawnmower(region: ArrayLike, altitude: float, spacing: float, heading: float | None = None) -> FloatArray:
    """Boustrophedon key points (N, 3) x, y, z (m) over a simple polygon ``region`` (K, 2) m.

    Lines run along ``heading`` (rad, ENU; default the longest edge's),
    ``spacing`` m apart, the first and last half a spacing inside the region,
    at ``z = altitude``; each line contributes its two ends, alternating
    direction. A region narrower than one spacing gets one line through its
    middle.
    """
    poly = check_polygon(region)
    if not (spacing > 0 and math.isfinite(spacing)):
        raise PlanError(f"line spacing must be positive, got {spacing}")
    if not math.isfinite(altitude):
        raise PlanError(f"survey altitude must be finite, got {altitude}")
    psi = longest_edge_heading(poly) if heading is None else float(heading)
    c, s = math.cos(psi), math.sin(psi)
    # Frame (u along the lines, w across them).
    rot = np.array([[c, s], [-s, c]])
    q = poly @ rot.T
    w_lo, w_hi = float(q[:, 1].min()), float(q[:, 1].max())
    width = w_hi - w_lo
    n_lines = max(1, int(math.ceil(width / spacing - 1e-9)))
    offsets = w_lo + (width - (n_lines - 1) * spacing) / 2.0 + spacing * np.arange(n_lines)
    if n_lines == 1:
        offsets = np.array([0.5 * (w_lo + w_hi)])
    a, b = q, np.roll(q, -1, axis=0)
    lo, hi = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
    dw = b[:, 1] - a[:, 1]
    pts: list[tuple[float, float]] = []
    forward = True
    for w in offsets:
        # Half-open test so that a vertex on the line is counted once.
        hit = (w >= lo) & (w < hi) & (dw != 0)
        if not np.any(hit):
            hit = (w >= lo) & (w <= hi) & (dw != 0)
            if not np.any(hit):
                continue
        f = (w - a[hit, 1]) / dw[hit]
        u = a[hit, 0] + f * (b[hit, 0] - a[hit, 0])
        u0, u1 = float(u.min()), float(u.max())
        ends = [(u0, w), (u1, w)] if forward else [(u1, w), (u0, w)]
        pts.extend(ends)
        forward = not forward
    uv = np.array(pts, dtype=float)
    xy = uv @ rot  # back to the world frame (rot is orthonormal)
    return np.column_stack([xy, np.full(len(xy), float(altitude))])


def lawnmower_yaw(path: ArrayLike) -> FloatArray:
    """Key points (N, 4) x, y, z, yaw: yaw along each line, turning through the crossing.

    ``path`` is :func:`lawnmower`'s (N, 3) output (pairs of line ends). The
    camera looks along the track, so yaw is the line's direction; between two
    lines it turns by pi towards the side of the crossing, and the yaw is
    unwrapped (continuous, may exceed pi).
    """
    p = np.asarray(path, dtype=float)
    n = len(p)
    yaw = np.zeros(n)
    for i in range(0, n, 2):
        j = min(i + 1, n - 1)
        d = p[j, :2] - p[i, :2]
        yaw[i] = yaw[j] = math.atan2(d[1], d[0]) if np.hypot(*d) > 0 else (yaw[i - 1] if i else 0.0)
    # Unwrap so that each pi turn goes towards the crossing direction.
    out = yaw.copy()
    for i in range(2, n, 2):
        prev = out[i - 1]
        cross_dir = p[i, :2] - p[i - 1, :2]
        heading = np.array([math.cos(prev), math.sin(prev)])
        side = heading[0] * cross_dir[1] - heading[1] * cross_dir[0]
        delta = (yaw[i] - prev + math.pi) % (2 * math.pi) - math.pi
        if abs(abs(delta) - math.pi) < 1e-6:
            delta = math.pi if side >= 0 else -math.pi
        out[i] = prev + delta
        if i + 1 < n:
            out[i + 1] = out[i]
    return np.column_stack([p, out])
