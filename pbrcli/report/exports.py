"""Tabular and GIS exports of the report: ``pbrs.csv`` and ``pbrs.geojson``.

Rows are plain dicts built by :func:`pbr_row` from a report entry. Where the
log has a GPS origin, positions are converted to WGS84 with
:func:`pbrcli.geometry.geo.enu_to_geodetic` and the GeoJSON follows RFC 7946
(``[longitude, latitude, altitude]``); otherwise the GeoJSON holds local ENU
metres and says so in its ``pbrmap_coordinates`` member (GIS tools then need
to be told the frame). The tip azimuth is in degrees clockwise from north,
as a compass gives it.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

CSV_COLUMNS = (
    "id", "state", "status", "reason", "x_m", "y_m", "z_m", "latitude_deg", "longitude_deg", "altitude_m",
    "height_m", "width_max_m", "width_min_m", "height_to_width", "volume_m3", "mass_kg", "density_kg_m3",
    "com_height_m", "contact_area_m2", "alpha_deg", "alpha_half_tolerance_deg", "alpha_double_tolerance_deg",
    "tip_azimuth_deg", "toppling_acceleration_g", "toppling_acceleration_m_s2", "contact_tolerance_m",
    "surface_method", "n_points", "completeness", "n_frames", "dense_ply", "compact_ply", "compact_laz",
)


def _num(v: float | None, digits: int) -> float | None:
    if v is None or not math.isfinite(float(v)):
        return None
    return round(float(v), digits)


def azimuth_deg(direction_rad: float) -> float:
    """Compass azimuth (deg clockwise from north) of an ENU direction (rad counter-clockwise from east)."""
    return float((90.0 - math.degrees(direction_rad)) % 360.0)


def pbr_row(entry: Any) -> dict[str, Any]:
    """One PBR as a flat dict of :data:`CSV_COLUMNS` (None where not known)."""
    fr = entry.fragility
    ok = fr is not None and fr.ok
    pos = entry.position
    geo = entry.wgs84
    files = entry.target.reconstruction.files
    row: dict[str, Any] = {
        "id": entry.target.id, "state": entry.target.state, "status": entry.status, "reason": entry.reason,
        "x_m": _num(pos[0], 3), "y_m": _num(pos[1], 3), "z_m": _num(pos[2], 3),
        "latitude_deg": None if geo is None else _num(geo[0], 8),
        "longitude_deg": None if geo is None else _num(geo[1], 8),
        "altitude_m": None if geo is None else _num(geo[2], 3),
        "n_points": None if fr is None else fr.n_points,
        "completeness": _num(entry.target.reconstruction.completeness, 4),
        "n_frames": entry.target.n_frames,
        "dense_ply": files.get("dense.ply"), "compact_ply": files.get("compact.ply"),
        "compact_laz": files.get("compact.laz"),
        "contact_tolerance_m": None if fr is None else fr.contact_tolerance,
        "density_kg_m3": None if fr is None else fr.density,
    }
    if ok:
        assert fr is not None
        half, double = fr.alpha_half_tolerance, fr.alpha_double_tolerance
        row.update({
            "height_m": _num(fr.height, 3), "width_max_m": _num(fr.width_max, 3),
            "width_min_m": _num(fr.width_min, 3), "height_to_width": _num(fr.height_to_width, 3),
            "volume_m3": _num(fr.volume, 4), "mass_kg": _num(fr.mass, 1),
            "com_height_m": _num(fr.com_height, 3), "contact_area_m2": _num(fr.contact_area, 4),
            "alpha_deg": _num(fr.alpha_deg, 2),
            "alpha_half_tolerance_deg": None if half is None else _num(math.degrees(half), 2),
            "alpha_double_tolerance_deg": None if double is None else _num(math.degrees(double), 2),
            "tip_azimuth_deg": None if fr.direction is None else _num(azimuth_deg(fr.direction), 1),
            "toppling_acceleration_g": _num(fr.toppling_acceleration_g, 4),
            "toppling_acceleration_m_s2": _num(fr.toppling_acceleration, 3),
            "surface_method": fr.surface_method,
        })
    return {k: row.get(k) for k in CSV_COLUMNS}


def csv_text(rows: Sequence[Mapping[str, Any]]) -> str:
    """The rows as CSV (header :data:`CSV_COLUMNS`, empty cells for unknown values)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(CSV_COLUMNS), lineterminator="\n")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: "" if r.get(k) is None else r[k] for k in CSV_COLUMNS})
    return buf.getvalue()


def geojson(rows: Sequence[Mapping[str, Any]], georeferenced: bool,
            trace: FloatArray | None = None) -> dict[str, Any]:
    """A FeatureCollection: one Point per PBR (its properties = the CSV row) and the flight trace.

    ``trace`` is (N, 3): longitude, latitude, altitude when ``georeferenced``,
    else local x, y, z (m).
    """
    features: list[dict[str, Any]] = []
    for r in rows:
        if georeferenced and r.get("latitude_deg") is not None:
            coords = [r["longitude_deg"], r["latitude_deg"], r["altitude_m"]]
        elif r.get("x_m") is not None:
            coords = [r["x_m"], r["y_m"], r["z_m"]]
        else:
            continue
        features.append({"type": "Feature", "id": r["id"], "geometry": {"type": "Point", "coordinates": coords},
                         "properties": dict(r)})
    if trace is not None and len(trace) >= 2:
        digits = 8 if georeferenced else 3
        line = [[round(float(v), digits) if k < 2 else round(float(v), 3) for k, v in enumerate(p)] for p in trace]
        features.append({"type": "Feature", "id": "flight", "geometry": {"type": "LineString", "coordinates": line},
                         "properties": {"name": "flight trace"}})
    out: dict[str, Any] = {"type": "FeatureCollection", "features": features}
    out["pbrmap_coordinates"] = ("WGS84 longitude, latitude (deg), altitude (m)" if georeferenced else
                                 "local ENU metres (x east, y north, z up): the log has no GPS origin")
    return out
