"""The particle-filter arithmetic of 3D points tracking: generation, projection, weighting, resampling.

Pure functions over numpy arrays, vectorised over the m points of a target
(paper Algorithms 1 and 2). Frames: ``T_w_c`` maps the camera optical frame
(x right, y down, z forward, m) to the world (local ENU, m); pixels are
undistorted, ``u = fx x/z + cx``. Boxes are (xmin, ymin, xmax, ymax) px.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pbrcli.geometry.camera import CameraModel

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


def box_corners(box: FloatArray) -> FloatArray:
    """The four corners (4, 2) px of box (xmin, ymin, xmax, ymax), clockwise from the top-left."""
    x0, y0, x1, y1 = (float(v) for v in box)
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def enlarge_box(box: FloatArray, margin_px: float, width: int, height: int) -> FloatArray:
    """Box grown by ``margin_px`` on each side, clipped to the pixel centres [0, width-1] x [0, height-1]."""
    x0, y0, x1, y1 = (float(v) for v in box)
    return np.array([
        max(x0 - margin_px, 0.0), max(y0 - margin_px, 0.0),
        min(x1 + margin_px, width - 1.0), min(y1 + margin_px, height - 1.0)])


def near_edge(boxes: FloatArray, margin_px: float, width: int, height: int) -> BoolArray:
    """Which of (N, 4) boxes come closer than ``margin_px`` to the image border (they may cut the rock off).

    The border is the outer pixel centres: column 0 and ``width - 1``, row 0
    and ``height - 1``.
    """
    return np.asarray(
        (boxes[:, 0] < margin_px) | (boxes[:, 1] < margin_px)
        | (boxes[:, 2] > width - 1.0 - margin_px) | (boxes[:, 3] > height - 1.0 - margin_px))


def depth_range_from_ground(
    T_w_c: FloatArray, rays_c: FloatArray, ground_z: float, rock_height_max: float,
    ground_tolerance: float, depth_min: float, depth_max: float,
) -> tuple[float, float, bool]:
    """Depth range (m, along camera z) in which a box's rays can meet a rock standing on the ground.

    Each corner ray ``p(d) = o + d R_w_c r`` (r with z = 1, so d is the depth
    along the camera z axis) crosses the horizontal slab
    ``ground_z - ground_tolerance <= z <= ground_z + rock_height_max`` for d
    in some interval; a rock's points lie in that slab. Because a ray's world
    height per metre of depth is linear in the ray, the rays of every pixel
    of the box (convex combinations of the corners) cross the slab within
    ``[min of the corner entries, max of the corner exits]``. That interval,
    clamped to ``[depth_min, depth_max]``, is returned with True; when no
    corner ray meets the slab in the allowed range the fixed
    ``(depth_min, depth_max)`` is returned with False.
    """
    oz = float(T_w_c[2, 3])
    rz = rays_c @ T_w_c[2, :3]  # world height gained per metre of camera depth, (4,)
    top, bottom = ground_z + rock_height_max, ground_z - ground_tolerance
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = (top - oz) / rz, (bottom - oz) / rz
    level = np.abs(rz) < 1e-12
    inside_slab = bottom <= oz <= top
    lo = np.where(level, 0.0 if inside_slab else math.inf, np.minimum(a, b))
    hi = np.where(level, math.inf if inside_slab else -math.inf, np.maximum(a, b))
    lo = np.maximum(lo, 0.0)
    ok = hi > lo
    if not np.any(ok):
        return depth_min, depth_max, False
    d_min = max(float(lo[ok].min()), depth_min)
    d_max = min(float(hi[ok].max()), depth_max)
    if d_min >= d_max:
        return depth_min, depth_max, False
    return d_min, d_max, True


def generate_points(
    T_w_c: FloatArray, camera: CameraModel, box: FloatArray, m: int, d_min: float, d_max: float,
    rng: np.random.Generator,
) -> FloatArray:
    """Paper Algorithm 1: m world points (m, 3) spread through the viewing frustum of ``box``.

    The corners' rays ``r_j = K^-1 [u_j, v_j, 1]`` are mixed with random convex
    weights ``a_j = U_j / sum U`` (U_j ~ U(0, 1)), and the mixed ray (z = 1)
    is scaled by a depth ``d ~ U(d_min, d_max)`` along the camera z axis:
    ``p_c = d sum_j a_j r_j``, ``p_w = T_w_c p_c``. Every point therefore
    projects inside ``box`` (a convex combination of its corners) at a depth
    in [d_min, d_max]. The result is Fortran-ordered (each coordinate
    contiguous), the layout the update is fastest on.
    """
    rays = camera.rays(box_corners(box))  # (4, 3), z = 1
    weights = rng.random((4, m))
    weights /= weights.sum(axis=0)
    depth = rng.uniform(d_min, d_max, m)
    points_c = (rays.T @ weights) * depth  # (3, m)
    return np.asarray((T_w_c[:3, :3] @ points_c + T_w_c[:3, 3:4]).T)


def project_T(T_c_w: FloatArray, camera: CameraModel, points_T: FloatArray) -> tuple[FloatArray, BoolArray]:
    """Pixels (2, m), rows u and v, of world points given as (3, m) rows, seen by camera ``T_c_w``; and ``z > 0``.

    ``p_c = R_c_w p + t_c_w``, ``u = fx x/z + cx``, ``v = fy y/z + cy``.
    Points behind the camera get finite dummy pixels and False: callers must
    mask them (they never count as inside a box).
    """
    pc = T_c_w[:3, :3] @ points_T
    pc += T_c_w[:3, 3:4]
    z = pc[2]
    in_front = z > 1e-9
    uv = pc[:2] / np.where(in_front, z, 1.0)
    K = camera.K
    uv *= np.array([[K[0, 0]], [K[1, 1]]])
    uv += np.array([[K[0, 2]], [K[1, 2]]])
    return uv, in_front


def project(T_c_w: FloatArray, camera: CameraModel, points: FloatArray) -> tuple[FloatArray, BoolArray]:
    """Pixels (m, 2) of world points (m, 3) seen by the camera ``T_c_w`` (world -> optical), and ``z > 0``."""
    uv, in_front = project_T(T_c_w, camera, points.T)
    return uv.T, in_front


def inside_boxes(uv: FloatArray, in_front: BoolArray, boxes: FloatArray) -> BoolArray:
    """(N, m) mask: pixel j of (m, 2) ``uv`` lies inside box i of (N, 4) ``boxes`` (closed) and in front of the camera."""
    u, v = uv[None, :, 0], uv[None, :, 1]
    return np.asarray(
        (u >= boxes[:, 0:1]) & (u <= boxes[:, 2:3]) & (v >= boxes[:, 1:2]) & (v <= boxes[:, 3:4]) & in_front[None, :])


def count_inside(T_c_w: FloatArray, camera: CameraModel, points: FloatArray, boxes: FloatArray) -> NDArray[np.int64]:
    """(N,) number of the (m, 3) world points that project inside each of (N, 4) boxes from in front of the camera."""
    uv, in_front = project_T(T_c_w, camera, points.T)
    u, v = uv[0], uv[1]
    inside = ((u >= boxes[:, 0:1]) & (u <= boxes[:, 2:3]) & (v >= boxes[:, 1:2]) & (v <= boxes[:, 3:4])
              & in_front)
    return np.asarray(inside.sum(axis=1), dtype=np.int64)


def box_coordinates(
    T_c_w: FloatArray, camera: CameraModel, points_T: FloatArray, box: FloatArray,
) -> tuple[FloatArray, BoolArray]:
    """Projections of (3, m) world points in box units: (2, m) offsets from the box centre over the half-box; ``z > 0``.

    ``d_u = (u - c_u) / (w/2)``, ``d_v = (v - c_v) / (h/2)`` with (u, v) the
    pixel of the point (see :func:`project_T`), c the box centre, w and h its
    width and height: the point projects inside the (closed) box exactly when
    ``|d_u| <= 1`` and ``|d_v| <= 1``. The pixel scale and the box are folded
    into the camera transform: with ``d = a (x/z) + b`` per row,
    ``d = (a x + b z) / z``, so one 3x4 matrix ``S [R_c_w | t_c_w]``
    (``S = [[a_u, 0, b_u], [0, a_v, b_v], [0, 0, 1]]``) takes the points
    straight to ``(d z, z)`` and a single division is left.
    """
    A = _box_units_matrix(T_c_w, camera, box)
    pc = A[:, :3] @ points_T
    pc += A[:, 3:4]
    return _divide_by_depth(pc)


def _box_units_matrix(T_c_w: FloatArray, camera: CameraModel, box: FloatArray) -> FloatArray:
    """The (3, 4) matrix ``S [R_c_w | t_c_w]`` of :func:`box_coordinates`: world point -> (d_u z, d_v z, z)."""
    x0, y0, x1, y1 = np.asarray(box, dtype=float).tolist()
    bw, bh = x1 - x0, y1 - y0
    (fx, _, cx), (_, fy, cy), _ = np.asarray(camera.K, dtype=float).tolist()
    S = np.array([[2.0 * fx / bw, 0.0, (2.0 * cx - x0 - x1) / bw],
                  [0.0, 2.0 * fy / bh, (2.0 * cy - y0 - y1) / bh],
                  [0.0, 0.0, 1.0]])
    return np.asarray(S @ T_c_w[:3])


def _divide_by_depth(pc: FloatArray) -> tuple[FloatArray, BoolArray]:
    """Rows (d_u z, d_v z, z) (3, m) -> box units (2, m) (a view of ``pc``, divided in place) and ``z > 0``."""
    z = pc[2]
    in_front = z > 1e-9
    d = pc[:2]
    # the common case (the whole cloud ahead of the camera) needs no masked divisor
    d /= z if in_front.all() else np.where(in_front, z, 1.0)
    return d, in_front


def mixture_weights(d: FloatArray, in_front: BoolArray, box: FloatArray, w1: float, w2: float) -> FloatArray:
    """The observation model of :func:`observation_weights` from box units ``d`` (2, m) of :func:`box_coordinates`.

    With ``S_x = diag((w/2)^2, (h/2)^2)``, ``N(p; c_x, S_x) = exp(-|d|^2 / 2)
    / (2 pi (w/2) (h/2))`` and ``U_x = 1/(w h)`` where ``max(|d_u|, |d_v|) <=
    1``, tested as ``max(d_u^2, d_v^2) <= 1`` (the same set: squaring is
    monotonic and 1 exact). ``d`` is overwritten. Units: 1/px^2.
    """
    x0, y0, x1, y1 = np.asarray(box, dtype=float).tolist()
    bw, bh = x1 - x0, y1 - y0
    sq = np.square(d, out=d)
    inside = np.maximum(sq[0], sq[1]) <= 1.0
    f = np.add(sq[0], sq[1])
    f *= -0.5
    np.exp(f, out=f)
    f *= w1 / (0.5 * math.pi * bw * bh)  # 1 / (2 pi (w/2) (h/2))
    np.add(f, w2 / (bw * bh), out=f, where=inside)
    if not in_front.all():
        f *= in_front
    return f


def observation_weights(uv: FloatArray, in_front: BoolArray, box: FloatArray, w1: float, w2: float) -> FloatArray:
    """Paper Algorithm 2 observation model ``f(p|x) = w1 N(p; c_x, S_x) + w2 U_x(p)`` at pixels (2, m) (rows u, v).

    ``c_x`` is the box centre, ``S_x = diag((w/2)^2, (h/2)^2)`` px^2 from the
    box width w and height h, ``U_x = 1/(w h)`` inside the box and 0
    outside. Points behind the camera weigh 0. Units: 1/px^2.
    """
    x0, y0, x1, y1 = (float(b) for b in box)
    bw, bh = x1 - x0, y1 - y0
    d = uv * np.array([[2.0 / bw], [2.0 / bh]])
    d -= np.array([[(x0 + x1) / bw], [(y0 + y1) / bh]])
    return mixture_weights(d, in_front, box, w1, w2)


def systematic_copies(weights: FloatArray, rng: np.random.Generator) -> NDArray[np.intp]:
    """Copies (m,) of each of m non-negative weights that a systematic (low-variance) resampling takes; they sum to m.

    One draw ``u ~ U[0, 1)``; sample j (j = 0 .. m-1) sits at ``(1 - u + j)
    W / m`` (W the total weight; the offset ``1 - u`` is uniform on (0, 1])
    and takes the point i whose cumulative weight interval ``[C_(i-1), C_i)``
    holds it. Counting the samples below each ``C_i`` gives ``N_i =
    floor(m C_i / W + u)`` (exact but where ``m C_i / W + u`` is an integer,
    probability zero), at most ``floor(m + u) = m``; point i takes ``N_i -
    N_(i-1)`` copies: floor or ceil of ``m w_i / W``, zero-weight points
    none. O(m), no search. Raises ValueError when W is not positive and finite.
    """
    m = weights.shape[0]
    cum = np.add.accumulate(weights)  # np.cumsum's own overhead is a microsecond more at m = 2000
    total = float(cum[-1])
    if not 0.0 < total < math.inf:
        raise ValueError("systematic resampling needs a positive, finite total weight")
    scale = m / total
    if scale < math.inf:
        cum *= scale
    else:  # a tiny total weight: normalise first so that m / W cannot overflow
        cum /= total
        cum *= m
    cum += rng.random()
    below = cum.astype(np.intp)
    copies = np.empty_like(below)
    copies[0] = below[0]
    np.subtract(below[1:], below[:-1], out=copies[1:])
    return copies


def systematic_resample(weights: FloatArray, rng: np.random.Generator) -> NDArray[np.intp]:
    """Indices (m,) of a systematic resampling of m non-negative weights, in increasing order.

    Point i appears ``systematic_copies(weights, rng)[i]`` times (see
    :func:`systematic_copies`): floor or ceil of ``m w_i / W`` times,
    zero-weight points never. Raises ValueError when W is not positive and finite.
    """
    copies = systematic_copies(weights, rng)
    return np.repeat(np.arange(copies.shape[0]), copies)


_TWO_PI_32 = np.float32(2.0 * math.pi)


def gaussian_noise(m: int, std: float, rng: np.random.Generator) -> FloatArray:
    """(3, m) float64 independent draws of ``N(0, std^2)`` (m when std is in m), by the Box-Muller transform.

    For pairs ``(u1, u2)`` of uniforms, ``r = std sqrt(-2 ln(1 - u1))`` and
    ``theta = 2 pi u2`` give two independent normals ``r cos(theta)`` and
    ``r sin(theta)``. ``u1`` is a float64 uniform (53 bits: the tail reaches
    8.5 std, as a float64 draw's does), the angle a float32 one: its sine and
    cosine are numpy's vectorised float32 functions, relative error about
    1e-7, a few nanometres at std = 0.1 m. About twice as fast as
    ``Generator.standard_normal``, whose ziggurat was most of a target update.
    """
    n = 3 * m
    half = (n + 1) // 2
    r = rng.random(half)
    np.subtract(1.0, r, out=r)  # (0, 1]: the logarithm stays finite
    np.log(r, out=r)
    r *= -2.0 * std * std
    np.sqrt(r, out=r)
    theta = rng.random(half, dtype=np.float32)
    theta *= _TWO_PI_32
    out = np.empty((2, half))
    np.multiply(r, np.cos(theta), out=out[0])
    np.multiply(r, np.sin(theta, out=theta), out=out[1])
    return out.reshape(-1)[:n].reshape(3, m)


def update_points(
    points: FloatArray, T_c_w: FloatArray, camera: CameraModel, box: FloatArray,
    noise_std: float, w1: float, w2: float, rng: np.random.Generator,
) -> FloatArray | None:
    """Paper Algorithm 2: one particle-filter update of (m, 3) world points with one box; None if all weights are 0.

    ``q_i = p_i + e_i``, ``e_i ~ N(0, noise_std^2 I)`` (m; :func:`gaussian_noise`);
    the NOISY points are projected and weighed by the observation model
    (:func:`observation_weights`, here through :func:`box_coordinates` and
    :func:`mixture_weights`; the authors' code weighs the pre-noise
    projections, a slip method.md corrects), then resampled by
    :func:`systematic_copies`. Works on the (3, m) transpose, so a
    Fortran-ordered (m, 3) input (as :func:`generate_points` and this
    function return) is the fast case.
    """
    m = points.shape[0]
    # homogeneous rows (x, y, z, 1): the projection to box units is then one matrix product, no broadcast add
    noisy_h = np.empty((4, m))
    noisy = noisy_h[:3]
    np.add(gaussian_noise(m, noise_std, rng), points.T, out=noisy)
    noisy_h[3] = 1.0
    d, in_front = _divide_by_depth(_box_units_matrix(T_c_w, camera, box) @ noisy_h)
    weights = mixture_weights(d, in_front, box, w1, w2)
    total = float(weights.sum())
    if not 0.0 < total < math.inf:
        return None
    copies = systematic_copies(weights, rng)
    # repeating whole columns of the (3, m) rows: one pass, no index array
    return np.asarray(np.repeat(noisy, copies, axis=1).T)
