"""Ground truth of a simulated world: what a perfect PBR mapper would report.

Per PBR: the balanced rock's centre (its centre of mass), volume and centre
of mass (signed tetrahedra over its closed mesh), basal contact points, the
minimum tipping angle alpha and its direction
(:func:`pbrcli.analysis.tipping.min_tipping_angle`: for each edge of the
contact outline seen from above, ``atan(d / (c_z - z0))``), and the bounding
vertical cylinder of rock and pedestal above the ground. Lengths metres,
angles degrees and radians (both given), volume m^3, local ENU frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.analysis.solid import mesh_mass_properties
from pbrcli.analysis.tipping import TippingResult, min_tipping_angle
from pbrcli.io.digest import log_digest
from pbrcli.sim.world import PbrModel, World

FloatArray = NDArray[np.float64]

TRUTH_FORMAT_VERSION = 1


@dataclass(frozen=True)
class RockTruth:
    """Mass properties and stability of one rock resting on a flat contact."""

    volume: float
    centre_of_mass: FloatArray
    contact_xy: FloatArray
    contact_z: float
    tipping: TippingResult


def basal_contact(vertices: FloatArray, tolerance: float = 1e-3) -> tuple[FloatArray, float]:
    """Contact of a rock resting on a horizontal plane: the xy of vertices within ``tolerance`` (m) of its lowest z."""
    z0 = float(vertices[:, 2].min())
    return np.asarray(vertices[vertices[:, 2] <= z0 + tolerance, :2]), z0


def rock_truth(vertices: FloatArray, triangles: NDArray[np.int32], contact_xy: FloatArray | None = None,
               contact_z: float | None = None) -> RockTruth:
    """Volume, centre of mass and minimum tipping angle of a closed rock mesh.

    The contact defaults to :func:`basal_contact` (the rock on a flat floor).
    """
    if contact_xy is None or contact_z is None:
        contact_xy, contact_z = basal_contact(vertices)
    volume, com = mesh_mass_properties(vertices, triangles.astype(np.int64))
    tip = min_tipping_angle(contact_xy, com, contact_z)
    return RockTruth(volume, np.asarray(com, dtype=float), np.asarray(contact_xy, dtype=float), contact_z, tip)


def bounding_cylinder(points: FloatArray, z_floor: float) -> dict[str, Any]:
    """Smallest-radius vertical cylinder about the points' horizontal bounding-box centre.

    ``z_min`` is ``z_floor`` (the ground under the PBR: the pedestal's buried
    part is not part of what a UAV sees), ``z_max`` the highest point.
    """
    above = points[points[:, 2] >= z_floor]
    lo, hi = above[:, :2].min(axis=0), above[:, :2].max(axis=0)
    centre = 0.5 * (lo + hi)
    radius = float(np.linalg.norm(above[:, :2] - centre, axis=1).max())
    return {"centre": [float(centre[0]), float(centre[1])], "radius": radius,
            "z_min": float(z_floor), "z_max": float(above[:, 2].max())}


def _r(x: float, nd: int = 6) -> float:
    return float(round(float(x), nd))


def _vec(a: FloatArray, nd: int = 6) -> list[float]:
    return [_r(v, nd) for v in np.asarray(a, dtype=float).ravel()]


def pbr_truth(pbr: PbrModel, world: World) -> dict[str, Any]:
    """The truth record of one PBR (JSON-ready)."""
    rt = rock_truth(pbr.rock.vertices, pbr.rock.triangles, pbr.contact_xy, pbr.contact_z)
    ground = float(world.heightfield.height_at(np.array(pbr.position))[0])
    cyl = bounding_cylinder(np.vstack([pbr.rock.vertices, pbr.pedestal.vertices]), ground)
    v = pbr.rock.vertices
    return {
        "id": pbr.index,
        "centre": _vec(rt.centre_of_mass),
        "rock_bbox": {"min": _vec(v.min(axis=0)), "max": _vec(v.max(axis=0))},
        "b_cylinder": {"centre": _vec(np.array(cyl["centre"])), "radius": _r(cyl["radius"]),
                       "z_min": _r(cyl["z_min"]), "z_max": _r(cyl["z_max"])},
        "volume": _r(rt.volume, 8),
        "centre_of_mass": _vec(rt.centre_of_mass),
        "ground_z": _r(ground),
        "contact_z": _r(rt.contact_z),
        "contact_points": [_vec(np.array([p[0], p[1], rt.contact_z])) for p in rt.contact_xy],
        "contact_outline": [_vec(p) for p in rt.tipping.outline],
        "alpha_deg": _r(math.degrees(rt.tipping.alpha)),
        "alpha_rad": _r(rt.tipping.alpha, 8),
        "alpha_direction_deg": _r(math.degrees(rt.tipping.direction)),
        "alpha_direction_rad": _r(rt.tipping.direction, 8),
    }


def distractor_truth(index: int, vertices: FloatArray) -> dict[str, Any]:
    """The truth record of one distractor boulder: its centre and bounding box."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    return {"id": index, "centre": _vec(0.5 * (lo + hi)), "bbox": {"min": _vec(lo), "max": _vec(hi)}}


def log_sha256(log: str | Path) -> str:
    """sha256 of a log (a bag file, or a bag folder's files in path order): the digest replay records."""
    return log_digest([log])


def world_truth(world: World) -> dict[str, Any]:
    """The truth of a whole world (no log digest, mesh or trajectory files yet: the survey adds them)."""
    return {
        "format_version": TRUTH_FORMAT_VERSION,
        "scenario": world.scenario.name,
        "seed": world.scenario.seed,
        "frame": "local ENU (MAVROS local_position), metres; origin on the ground at take-off",
        "gps_origin": world.gps_origin.to_dict(),
        "home": [_r(world.home[0]), _r(world.home[1])],
        "pbrs": [pbr_truth(p, world) for p in world.pbrs],
        "distractors": [distractor_truth(i + 1, d.vertices) for i, d in enumerate(world.distractors)],
    }
