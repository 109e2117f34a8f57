"""Reading what ``pbrmap plan`` plans for: a target (RUN targets.json, a b-cylinder, or points) or a region.

Target files, any of:

- a RUN's ``targets.json`` (``{"targets": [...]}``): the target chosen by id
  (the only one when there is one); its b-cylinder when present, else its
  points file (``points/<id>.npy`` beside targets.json) for a fit; the GPS
  origin and camera from the RUN's ``run.json``;
- ``{"b_cylinder": {"centre": [x, y], "z_min", "z_max", "radius"}}``;
- ``{"points": [[x, y, z], ...]}`` (a b-cylinder is fitted);
- ``{"centre": [x, y, z]}`` (estimation only).

Any of them may carry ``"gps_origin": {"latitude", "longitude", "altitude"}``
and (but for targets.json) ``"ground_z"`` (m, local frame: the highest ground
under the mapping circles, for the base circle). A RUN's take-off height is
not used for it: the ground at a rock can lie metres above or below the
take-off point (blender_field: -1.9 to +2.2 m), and a base circle kept
0.8 m above the wrong ground could be flown into the hill.

Regions: GeoJSON (a Polygon, or a Feature / FeatureCollection whose first
feature is a Polygon; the outer ring, WGS84 longitude, latitude), converted
to local ENU about the GPS origin (given, else the ring's first vertex at
altitude 0); or ``{"polygon": [[x, y], ...]}`` in local metres.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.geo import GeoError, GeoOrigin, geodetic_to_enu
from pbrcli.planning.bcylinder import BCylinder, fit_b_cylinder
from pbrcli.planning.errors import PlanError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TargetInput:
    """A target to plan for: its centre (3,) m, b-cylinder when known, id, origin, camera and RUN folder."""

    centre: FloatArray
    b_cylinder: BCylinder | None
    target_id: int | None
    origin: GeoOrigin | None
    camera: CameraModel | None
    run_dir: Path | None
    ground_z: float | None = None  # m, the highest ground under the mapping circles (the file's ground_z)


def read_json(path: Path) -> Any:
    """Parse a JSON file; :class:`PlanError` naming the path when missing or malformed."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PlanError("file not found", path) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PlanError(f"not valid JSON ({exc})", path) from None
    except OSError as exc:
        raise PlanError(f"cannot read ({exc.strerror})", path) from None


def _vec3(value: Any, what: str, path: Path) -> FloatArray:
    try:
        v = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise PlanError(f"{what} must be 3 numbers", path) from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise PlanError(f"{what} must be 3 finite numbers", path)
    return v


def _origin(data: Any, path: Path) -> GeoOrigin | None:
    if isinstance(data, dict) and data.get("gps_origin"):
        try:
            return GeoOrigin.from_dict(data["gps_origin"])
        except GeoError as exc:
            raise PlanError(f"gps_origin: {exc.message}", path) from None
    return None


def _camera_from_run(run: Any) -> CameraModel | None:
    cam = run.get("camera") if isinstance(run, dict) else None
    if not isinstance(cam, dict):
        return None
    try:
        model = CameraModel(K=np.asarray(cam["K"], dtype=float), width=int(cam["width"]), height=int(cam["height"]))
    except (KeyError, TypeError, ValueError):
        return None
    return model if model.is_valid() else None


def _cylinder(data: Any, path: Path) -> BCylinder:
    try:
        return BCylinder.from_dict(data)
    except PlanError as exc:
        raise PlanError(exc.message, path) from None


def _fit(points: Any, path: Path) -> BCylinder:
    try:
        return fit_b_cylinder(np.asarray(points, dtype=float))
    except (PlanError, TypeError, ValueError) as exc:
        msg = exc.message if isinstance(exc, PlanError) else "points must be [[x, y, z], ...] numbers"
        raise PlanError(msg, path) from None


def load_target(path: Path, target_id: int | None = None) -> TargetInput:
    """Read a target file (module docstring); :class:`PlanError` with the path on missing fields."""
    data = read_json(path)
    if not isinstance(data, dict):
        raise PlanError("a target file must hold a JSON object", path)
    origin = _origin(data, path)
    if "targets" in data:
        return _from_run(path, data, target_id)
    if data.get("b_cylinder") is not None:
        cyl = _cylinder(data["b_cylinder"], path)
        centre = _vec3(data["centre"], "centre", path) if data.get("centre") is not None else cyl.centre_3d
        return TargetInput(centre, cyl, _id(data), origin, None, None, _ground_z(data))
    if data.get("points") is not None:
        cyl = _fit(data["points"], path)
        centre = np.asarray(data["points"], dtype=float).mean(axis=0)
        return TargetInput(centre, cyl, _id(data), origin, None, None, _ground_z(data))
    if data.get("centre") is not None:
        return TargetInput(_vec3(data["centre"], "centre", path), None, _id(data), origin, None, None,
                           _ground_z(data))
    raise PlanError("target file has none of 'targets', 'b_cylinder', 'points' or 'centre'", path)


def _ground_z(data: Any) -> float | None:
    v = data.get("ground_z") if isinstance(data, dict) else None
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _id(data: dict[str, Any]) -> int | None:
    v = data.get("id")
    return int(v) if isinstance(v, int) and not isinstance(v, bool) else None


def _from_run(path: Path, data: dict[str, Any], target_id: int | None) -> TargetInput:
    targets = data["targets"]
    if not isinstance(targets, list) or not targets:
        raise PlanError("targets.json holds no targets", path)
    if target_id is None:
        if len(targets) != 1:
            ids = ", ".join(str(t.get("id")) for t in targets if isinstance(t, dict))
            raise PlanError(f"targets.json holds {len(targets)} targets ({ids}): choose one with --id", path)
        tg = targets[0]
    else:
        found = [t for t in targets if isinstance(t, dict) and t.get("id") == target_id]
        if not found:
            raise PlanError(f"targets.json has no target with id {target_id}", path)
        tg = found[0]
    if not isinstance(tg, dict) or tg.get("centre") is None:
        raise PlanError(f"target {tg.get('id') if isinstance(tg, dict) else '?'} has no centre", path)
    run_dir = path.parent
    run = read_json(run_dir / "run.json") if (run_dir / "run.json").is_file() else {}
    origin = _origin(run, run_dir / "run.json") or _origin(data, path)
    cyl = None
    if tg.get("b_cylinder") is not None:
        cyl = _cylinder(tg["b_cylinder"], path)
    tid = int(tg["id"]) if isinstance(tg.get("id"), int) else None
    return TargetInput(_vec3(tg["centre"], "centre", path), cyl, tid, origin, _camera_from_run(run), run_dir)


def load_target_points(target: TargetInput, path: Path) -> BCylinder:
    """Fit a b-cylinder to a RUN target's points file (for mapping a target without a b-cylinder)."""
    if target.run_dir is None or target.target_id is None:
        raise PlanError("target has no b_cylinder and no points to fit one: it cannot be mapped", path)
    pfile = target.run_dir / "points" / f"{target.target_id}.npy"
    try:
        pts = np.load(pfile, allow_pickle=False)
    except (OSError, ValueError):
        raise PlanError(f"target {target.target_id} has no b_cylinder and its points file is unreadable",
                        pfile) from None
    return _fit(pts, pfile)


def load_region(path: Path, origin: GeoOrigin | None) -> tuple[FloatArray, GeoOrigin | None]:
    """A survey region (K, 2) m in local ENU and the GPS origin used (module docstring)."""
    data = read_json(path)
    if isinstance(data, dict) and "polygon" in data:
        try:
            poly = np.asarray(data["polygon"], dtype=float)
        except (TypeError, ValueError):
            raise PlanError("polygon must be [[x, y], ...] numbers", path) from None
        return poly, origin or _origin(data, path)
    ring = _geojson_ring(data, path)
    if origin is None:
        origin = GeoOrigin(float(ring[0, 1]), float(ring[0, 0]), 0.0)
    try:
        enu = geodetic_to_enu(ring[:, 1], ring[:, 0], np.full(len(ring), origin.altitude), origin)
    except GeoError as exc:
        raise PlanError(exc.message, path) from None
    return np.asarray(enu[:, :2]), origin


def _geojson_ring(data: Any, path: Path) -> FloatArray:
    geom = data
    if isinstance(geom, dict) and geom.get("type") == "FeatureCollection":
        feats = geom.get("features") or []
        geom = feats[0] if feats else None
    if isinstance(geom, dict) and geom.get("type") == "Feature":
        geom = geom.get("geometry")
    if not isinstance(geom, dict) or geom.get("type") != "Polygon":
        raise PlanError("a region must be a GeoJSON Polygon (or a Feature of one) or {\"polygon\": [[x, y], ...]}",
                        path)
    try:
        ring = np.asarray(geom["coordinates"][0], dtype=float)[:, :2]
    except (KeyError, IndexError, TypeError, ValueError):
        raise PlanError("the GeoJSON Polygon has no valid outer ring of [longitude, latitude] points", path) from None
    return ring
