"""The simulated survey world built from a scenario: terrain, PBRs on pedestals, distractors.

Everything is in the local ENU frame, metres, with the origin on the ground
at the scenario's (0, 0), which is also the default take-off point
(``flight.home``), as a flight controller's local frame starts where it was
armed; the scenario's ``gps_origin`` is that point's WGS84 position.

- Terrain: a heightfield ``h(x, y) = sum_k A_k sin(k_k . (x, y) + phi_k)`` of
  eight random plane waves with wavelengths from half to twice
  ``area.wavelength``, scaled to the standard deviation ``area.relief`` (so
  slopes are about ``relief * 2 pi / wavelength``: gentle), on a grid of
  ``area.resolution`` over the area plus ``area.margin``; vertex colours are
  sand with smooth patches and per-vertex noise, so images have features.
- A PBR: a balanced rock (a noisy, tilted superquadric cut flat at its
  bottom so that the flat basal contact spans ``contact_fraction`` of the
  rock's width, or a mesh file cut the same way) resting on a pedestal (a
  superquadric knob buried in the ground with its top cut flat at
  ``pedestal_height`` above it).
- A distractor: a boulder cut flat a third of the way up (a broad base),
  sunk a little into the ground: not balanced.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull

from pbrcli.analysis.solid import mesh_mass_properties
from pbrcli.analysis.tipping import min_tipping_angle
from pbrcli.errors import ScenarioError
from pbrcli.geometry.geo import GeoOrigin
from pbrcli.sim.scenario import Scenario
from pbrcli.sim.shapes import (
    Mesh,
    flatten_above,
    flatten_below,
    radial_noise,
    rock_colors,
    rotation_tilt,
    sphere_grid,
    superquadric,
    undercut,
)

FloatArray = NDArray[np.float64]

KIND_TERRAIN, KIND_PBR, KIND_DISTRACTOR = "terrain", "pbr", "distractor"
MIN_ALPHA_DEG = 5.0  # a simulated PBR stands with at least this tipping angle


@dataclass(frozen=True)
class Heightfield:
    """Terrain heights ``z[j, i]`` (m) at grid points ``(x[i], y[j])``; bilinear in between."""

    x: FloatArray
    y: FloatArray
    z: FloatArray

    def height_at(self, xy: FloatArray) -> FloatArray:
        """Bilinearly interpolated terrain height (m) at (N, 2) points (clamped to the grid)."""
        p = np.atleast_2d(np.asarray(xy, dtype=float))
        dx, dy = self.x[1] - self.x[0], self.y[1] - self.y[0]
        fi = np.clip((p[:, 0] - self.x[0]) / dx, 0, len(self.x) - 1.000001)
        fj = np.clip((p[:, 1] - self.y[0]) / dy, 0, len(self.y) - 1.000001)
        i, j = fi.astype(int), fj.astype(int)
        u, v = fi - i, fj - j
        z = self.z
        return np.asarray((1 - u) * (1 - v) * z[j, i] + u * (1 - v) * z[j, i + 1]
                          + (1 - u) * v * z[j + 1, i] + u * v * z[j + 1, i + 1])


@dataclass(frozen=True)
class PbrModel:
    """One simulated PBR: the balanced rock, its pedestal, and the contact between them.

    ``contact_xy`` (K, 2) are the rock's basal vertices that rest on the
    pedestal's flat top at height ``contact_z`` (m).
    """

    index: int
    rock: Mesh
    pedestal: Mesh
    contact_z: float
    contact_xy: FloatArray
    position: tuple[float, float]


@dataclass(frozen=True)
class SceneObject:
    """One mesh of the world with what it is: ``kind`` terrain/pbr/distractor, ``index`` 1-based."""

    kind: str
    index: int
    part: str
    mesh: Mesh


@dataclass(frozen=True)
class World:
    """The whole simulated world of a scenario."""

    scenario: Scenario
    heightfield: Heightfield
    terrain: Mesh
    pbrs: tuple[PbrModel, ...]
    distractors: tuple[Mesh, ...]
    gps_origin: GeoOrigin
    home: tuple[float, float]

    @property
    def objects(self) -> tuple[SceneObject, ...]:
        """Every mesh, terrain first, then each PBR's rock and pedestal, then the distractors."""
        out = [SceneObject(KIND_TERRAIN, 0, "terrain", self.terrain)]
        for p in self.pbrs:
            out.append(SceneObject(KIND_PBR, p.index, "rock", p.rock))
            out.append(SceneObject(KIND_PBR, p.index, "pedestal", p.pedestal))
        for i, d in enumerate(self.distractors):
            out.append(SceneObject(KIND_DISTRACTOR, i + 1, "boulder", d))
        return tuple(out)


def _terrain(sc: Scenario, rng: np.random.Generator) -> tuple[Heightfield, Mesh, tuple[float, float]]:
    area = sc.sections["area"]
    (x0, y0), (x1, y1) = area["min"], area["max"]
    m, res = area["margin"], area["resolution"]
    xs = np.arange(x0 - m, x1 + m + res / 2, res)
    ys = np.arange(y0 - m, y1 + m + res / 2, res)
    gx, gy = np.meshgrid(xs, ys)
    n_waves = 8
    wl = area["wavelength"] * rng.uniform(0.5, 2.0, n_waves)
    ang = rng.uniform(0, 2 * np.pi, n_waves)
    k = (2 * np.pi / wl)[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    phase = rng.uniform(0, 2 * np.pi, n_waves)
    amp = wl / wl.sum()  # longer waves carry more height: gentle slopes
    z = np.tensordot(amp, np.sin(k[:, 0, None, None] * gx + k[:, 1, None, None] * gy
                                 + phase[:, None, None]), axes=1)
    z *= area["relief"] / max(float(z.std()), 1e-9)
    home_cfg = sc.sections["flight"]["home"]
    home = (0.0, 0.0) if home_cfg is None else (float(home_cfg[0]), float(home_cfg[1]))
    hf0 = Heightfield(xs, ys, z)
    z = z - float(hf0.height_at(np.array([[0.0, 0.0]]))[0])  # the local frame's origin is on the ground
    hf = Heightfield(xs, ys, z)
    verts = np.column_stack([gx.ravel(), gy.ravel(), z.ravel()])
    nx, ny = len(xs), len(ys)
    idx = np.arange(nx * ny).reshape(ny, nx)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]).astype(np.int32)
    flat = np.column_stack([verts[:, :2] / 8.0, np.zeros(len(verts))])
    patches = radial_noise(flat, rng, 1.0, n_waves=16)
    sand = np.array([0.66, 0.55, 0.42])
    scrub = np.array([0.33, 0.36, 0.22])
    mix = np.clip((patches - 0.6) * 2.5, 0, 1)[:, None]
    base = (1 - mix) * sand + mix * scrub
    colors = base * (1.0 + rng.normal(0, 0.13, (len(verts), 1)) + 0.1 * patches[:, None])
    return hf, Mesh(verts, tris, np.clip(colors, 0, 1)), home


def _cut_for_contact(v: FloatArray, fraction: float) -> float:
    """The height of the basal cut whose flat face spans ``fraction`` of the rock's width.

    Bisection on the cut height: the flat face's half-width (largest
    horizontal distance of a clamped vertex from their centroid) grows
    monotonically with the cut height for a star-shaped rock.
    """
    width = 0.5 * float(np.ptp(v[:, 0]) + np.ptp(v[:, 1])) / 2.0
    target = fraction * width
    lo, hi = float(v[:, 2].min()), float(v[:, 2].min() + 0.5 * np.ptp(v[:, 2]))
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        below = v[v[:, 2] < mid, :2]
        half = 0.0 if len(below) < 3 else float(np.linalg.norm(below - below.mean(0), axis=1).max())
        lo, hi = (mid, hi) if half < target else (lo, mid)
    cut = 0.5 * (lo + hi)
    # A rock whose lowest vertices are far apart (a sharp corner down) can leave fewer than
    # three below the midpoint: then the first height tested with a face of three or more.
    return cut if int((v[:, 2] < cut).sum()) >= 3 else hi


def _fibonacci_sphere(n: int) -> FloatArray:
    """``n`` nearly uniform unit vectors (the Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = np.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _settle(v: FloatArray, tris: NDArray[np.int32], fraction: float, flank_deg: float = 0.0,
            ) -> tuple[FloatArray, NDArray[np.bool_], float]:
    """Let a rock come to rest on its lowest side, then cut its flat basal contact.

    A rock at rest on a plane with outward normal ``-n`` has its centre of
    mass ``c`` at the height ``h(n) = max_v (v - c) . n`` (the support
    function) above the plane; it is in stable equilibrium at a local
    minimum of ``h``, where ``c`` lies plumb above the support point. From
    the rock's current down direction, descend ``h`` over a Fibonacci
    lattice of directions (8 degree neighbourhoods), rotate the found
    direction to ``-z``, and cut the bottom (:func:`_cut_for_contact`).
    Returns the cut vertices, the mask of the flat-face vertices and the
    cut height (m).
    """
    from scipy.spatial.transform import Rotation

    _, com = mesh_mass_properties(v, tris.astype(np.int64))
    dirs = _fibonacci_sphere(1500)
    support = ((v - com) @ dirs.T).max(axis=0)
    cos_nb = np.cos(np.radians(8.0))
    k = int(np.argmax(dirs @ np.array([0.0, 0.0, -1.0])))
    for _ in range(200):
        nb = np.flatnonzero(dirs @ dirs[k] > cos_nb)
        j = int(nb[np.argmin(support[nb])])
        if j == k:
            break
        k = j
    rot, _ = Rotation.align_vectors(np.array([[0.0, 0.0, -1.0]]), dirs[k][None, :])
    w = (v - com) @ rot.as_matrix().T + com
    # The lattice leaves a few degrees of error, enough for a boxy base to rest on a
    # corner: roll the rock (damped) towards its centre of mass and keep the stablest.
    best: tuple[float, FloatArray, NDArray[np.bool_], float] | None = None
    for _ in range(40):
        cut = _cut_for_contact(w, fraction)
        wc, flat = flatten_below(w, cut)
        wc = undercut(wc, flat, cut, flank_deg)
        _, c = mesh_mass_properties(wc, tris.astype(np.int64))
        alpha = min_tipping_angle(wc[flat, :2], c, cut).alpha
        if best is None or alpha > best[0]:
            best = (alpha, wc, flat, cut)
        if np.degrees(alpha) >= 2 * MIN_ALPHA_DEG:
            break
        off = c[:2] - wc[flat, :2].mean(axis=0)
        d = float(np.hypot(off[0], off[1]))
        # Tilting by -angle about the horizontal axis normal to the offset lowers the
        # side under the centre of mass.
        angle = 0.5 * float(np.arctan2(d, c[2] - cut))
        axis_az = float(np.arctan2(off[1], off[0])) + np.pi / 2
        w = (w - c) @ rotation_tilt(-angle, axis_az, 0.0).T + c
    assert best is not None
    return best[1], best[2], best[3]


def _load_mesh_rock(path: str, scale: float) -> tuple[FloatArray, NDArray[np.int32], FloatArray | None]:
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(Path(path))
    if len(mesh.triangles) == 0:
        raise ScenarioError("mesh file has no triangles", path)
    mesh.remove_duplicated_vertices()
    mesh.remove_degenerate_triangles()
    mesh.remove_unreferenced_vertices()
    if not mesh.is_watertight():
        raise ScenarioError("mesh is not closed (watertight) after merging duplicate vertices", path)
    v = np.asarray(mesh.vertices, dtype=float) * scale
    t = np.asarray(mesh.triangles, dtype=np.int32)
    vol_signed = float(np.einsum("ij,ij->i", v[t[:, 0]], np.cross(v[t[:, 1]], v[t[:, 2]])).sum())
    if vol_signed < 0:
        t = t[:, ::-1].copy()  # inward-wound scan: flip so normals point out
    _, com = mesh_mass_properties(v, t.astype(np.int64))
    v = v - np.array([com[0], com[1], v[:, 2].min()])
    cols = np.asarray(mesh.vertex_colors, dtype=float) if mesh.has_vertex_colors() else None
    return v, t, cols


def _pbr(index: int, item: dict[str, Any], rng: np.random.Generator, hf: Heightfield) -> PbrModel:
    x, y = item["position"]
    s = float(item["size"])
    ground = float(hf.height_at(np.array([[x, y]]))[0])
    tilt_max = np.radians(item["tilt_deg"] if item["tilt_deg"] is not None else rng.uniform(0, 12))
    azimuth, yaw = float(rng.uniform(0, 2 * np.pi)), float(rng.uniform(0, 2 * np.pi))
    if item["mesh"] is not None:
        v0, tris, cols = _load_mesh_rock(item["mesh"], float(item["mesh_scale"]))
    else:
        semi = (0.5 * s * rng.uniform(0.85, 1.0), 0.5 * s * rng.uniform(0.6, 0.9),
                0.5 * s * float(item["aspect"]))
        v0 = superquadric(semi, (rng.uniform(0.5, 0.9), rng.uniform(0.6, 1.0)), rng)
        _, _, tris = sphere_grid(32, 64)
        cols = None
    v, flat, cut = _settle(v0 @ rotation_tilt(float(tilt_max), azimuth, yaw).T, tris,
                           float(item["contact_fraction"]), float(item["contact_flank_deg"]))
    base_centre = v[flat, :2].mean(axis=0)
    # Pedestal: a knob centred on the ground, its top cut flat at pedestal_height.
    h = float(item["pedestal_height"])
    ps = float(item["pedestal_size"]) if item["pedestal_size"] is not None else 1.2 * s
    psemi = (0.5 * ps * rng.uniform(0.85, 1.0), 0.5 * ps * rng.uniform(0.7, 0.95), h / 0.75)
    pv = superquadric(psemi, (rng.uniform(0.4, 0.7), rng.uniform(0.6, 1.0)), rng, noise=0.05)
    pv = pv @ rotation_tilt(0.0, 0.0, float(rng.uniform(0, 2 * np.pi))).T
    _, _, ptris = sphere_grid(32, 64)
    pv, ptop = flatten_above(pv, h)
    pv = pv + np.array([x, y, ground])
    contact_z = ground + h
    v = v + np.array([x - base_centre[0], y - base_centre[1], contact_z - cut])
    hull = ConvexHull(pv[ptop, :2])
    on_top = np.all(v[flat, :2] @ hull.equations[:, :2].T + hull.equations[:, 2] <= 1e-9, axis=1)
    contact = v[flat][on_top, :2] if on_top.sum() >= 3 else v[flat, :2]
    rock_cols = cols if cols is not None else rock_colors(v, rng, (0.62, 0.56, 0.50))
    rock = Mesh(v, tris, rock_cols)
    pedestal = Mesh(pv, ptris, rock_colors(pv, rng, (0.52, 0.47, 0.42)))
    return PbrModel(index, rock, pedestal, contact_z, contact, (float(x), float(y)))


def _distractor(item: dict[str, Any], rng: np.random.Generator, hf: Heightfield) -> Mesh:
    x, y = item["position"]
    s = float(item["size"])
    semi = (0.5 * s * rng.uniform(0.8, 1.0), 0.5 * s * rng.uniform(0.6, 0.9), 0.5 * s * float(item["aspect"]))
    v = superquadric(semi, (rng.uniform(0.4, 0.8), rng.uniform(0.6, 1.0)), rng, n_lat=24, n_lon=48)
    v = v @ rotation_tilt(0.0, 0.0, float(rng.uniform(0, 2 * np.pi))).T
    v, _ = flatten_below(v, -semi[2] / 3.0)  # a broad base, a third of the way up
    ground = float(hf.height_at(np.array([[x, y]]))[0])
    v = v + np.array([x, y, ground + semi[2] / 3.0 - 0.05 * semi[2]])
    _, _, tris = sphere_grid(24, 48)
    return Mesh(v, tris, rock_colors(v, rng, (0.60, 0.55, 0.49)))


def build_world(sc: Scenario) -> World:
    """Build the world of a validated scenario, deterministically from its seed."""
    rng = np.random.default_rng([sc.seed, 1])
    hf, terrain, home = _terrain(sc, rng)
    pbrs = tuple(_pbr(i + 1, item, np.random.default_rng([sc.seed, 2, i]), hf)
                 for i, item in enumerate(sc.pbrs))
    distractors = tuple(_distractor(item, np.random.default_rng([sc.seed, 3, i]), hf)
                        for i, item in enumerate(sc.distractors))
    g = sc.sections["gps_origin"]
    origin = GeoOrigin(g["latitude"], g["longitude"], g["altitude"])
    return World(sc, hf, terrain, pbrs, distractors, origin, home)
