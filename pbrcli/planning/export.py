"""Plan files: plan.json, plan.csv, a QGroundControl ``.plan`` mission and GeoJSON of the path.

- ``plan.json``: the key points, the limits and the peaks measured, the
  timed samples, the exact trajectory (piece breaks and coefficients, so that
  another tool can evaluate it), the coverage of a mapping plan, the
  b-cylinder or survey region, and the GPS origin when known. Positions are
  local ENU metres, yaw radians (ENU: 0 = east, counter-clockwise, unwrapped).
- ``plan.csv``: one row a sample, ``t, x, y, z, yaw, vx, vy, vz, ax, ay, az``
  (+ ``depression_deg``, the gimbal's, for a plan with a gimbal schedule;
  + ``latitude, longitude, altitude_rel`` with a GPS origin). plan.json
  carries the same as ``gimbal_depression_deg`` per key point and
  ``samples.depression_deg``.
- ``plan.plan``: a QGroundControl plan (``fileType`` "Plan", version 1), one
  ``MAV_CMD_NAV_WAYPOINT`` (16) a key point in frame 3 (global, altitude
  relative to home) with its heading, bracketed by ``MAV_CMD_DO_SET_ROI_LOCATION``
  (195) on the rock and ``MAV_CMD_DO_SET_ROI_NONE`` (197) for estimation and
  mapping orbits. A plan with a gimbal schedule (mapping) gets a
  ``MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW`` (1000; the MAVLink gimbal v2
  command that PX4 and ArduPilot >= 4.3 run in missions) before the first
  orbit key point and wherever the depression changes: pitch = minus the
  depression (deg, positive up), yaw 0 relative to the vehicle (the vehicle
  yaws to the rock), rates NaN (null in the JSON), flags 0, all gimbals. Needs the GPS origin (the home position).
- ``plan.geojson``: a FeatureCollection with the path as a WGS84 LineString
  (RFC 7946: longitude, latitude, altitude) and, for orbits, the rock as a
  Point. Needs the GPS origin.

Samples are every 0.1 s, or sparser for long plans so that there are at
most 20000 of them (a 1 km^2 survey flies for a day and a half at 1 m/s).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.geometry.geo import GeoOrigin, enu_to_geodetic
from pbrcli.io.atomic import write_json, write_text
from pbrcli.planning.minsnap import Trajectory
from pbrcli.planning.plans import Plan

FloatArray = NDArray[np.float64]

FORMAT_VERSION = 1
SAMPLE_INTERVAL = 0.1  # s
MAX_SAMPLES = 20000
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_DO_SET_ROI_LOCATION = 195
MAV_CMD_DO_SET_ROI_NONE = 197
MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW = 1000
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_AUTOPILOT_PX4 = 12  # the authors flew PX4 through MAVROS
MAV_TYPE_QUADROTOR = 2


def sample_times(traj: Trajectory) -> FloatArray:
    """Sample times (s): every 0.1 s (sparser past 20000 samples), always including the end."""
    dt = max(SAMPLE_INTERVAL, traj.duration / (MAX_SAMPLES - 1))
    n = int(math.floor(traj.duration / dt + 1e-9)) + 1
    t: FloatArray = dt * np.arange(n, dtype=float)
    if traj.duration - t[-1] > 1e-9:
        t = np.append(t, traj.duration)
    return t


def _r(x: Any, nd: int = 6) -> Any:
    """Round floats (nested lists) to ``nd`` decimals: micrometres are below any use and keep files small."""
    return np.round(np.asarray(x, dtype=float), nd).tolist()


def enu_heading_deg(yaw: FloatArray) -> FloatArray:
    """Compass heading (deg, 0 = north, clockwise, in [0, 360)) of ENU yaw (rad, 0 = east, counter-clockwise)."""
    return np.asarray((90.0 - np.degrees(yaw)) % 360.0)


def plan_to_dict(plan: Plan, origin: GeoOrigin | None = None) -> dict[str, Any]:
    """The plan.json object of ``plan`` (see the module docstring)."""
    traj = plan.trajectory
    t = sample_times(traj)
    pos, vel, acc, yaw = traj.sample(t)
    out: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "kind": plan.kind,
        "target_id": plan.target_id,
        "t_start": plan.t_start,
        "duration": traj.duration,
        "keypoints": _r(plan.keypoints),
        "limits": {"v_max": traj.v_max, "a_max": traj.a_max, "yaw_rate_max_deg": math.degrees(traj.yaw_rate_max)},
        "measured": {"max_speed": traj.max_speed, "max_acceleration": traj.max_acceleration,
                     "max_yaw_rate_deg": math.degrees(traj.max_yaw_rate)},
        "samples": {"interval": float(t[1] - t[0]) if len(t) > 1 else 0.0, "t": _r(t, 4),
                    "x": _r(pos[:, 0]), "y": _r(pos[:, 1]), "z": _r(pos[:, 2]), "yaw": _r(yaw),
                    "vx": _r(vel[:, 0]), "vy": _r(vel[:, 1]), "vz": _r(vel[:, 2])},
        "trajectory": {"degree": traj.degree, "breaks": traj.breaks.tolist(), "coeffs": traj.coeffs.tolist(),
                       "coeffs_layout": "piece, power of s = (t - breaks[i]) / (breaks[i+1] - breaks[i]), (x, y, z, yaw)"},
        "coverage": plan.coverage.to_dict() if plan.coverage is not None else None,
        "b_cylinder": plan.b_cylinder.to_dict() if plan.b_cylinder is not None else None,
        "centre": _r(plan.centre) if plan.centre is not None else None,
        "n_circles": plan.n_circles,
        "survey": ({"region": _r(plan.region), "spacing": plan.spacing} if plan.region is not None else None),
        "gps_origin": origin.to_dict() if origin is not None else None,
    }
    dep = plan.depression_at(t)
    if plan.gimbal is not None and dep is not None:
        out["gimbal_depression_deg"] = _r(np.degrees(plan.gimbal), 4)
        out["samples"]["depression_deg"] = _r(np.degrees(dep), 4)
    return out


def trajectory_from_dict(data: dict[str, Any]) -> Trajectory:
    """Rebuild the exact :class:`Trajectory` of a plan.json object."""
    tr = data["trajectory"]
    lim, meas = data["limits"], data["measured"]
    return Trajectory(np.asarray(tr["breaks"], dtype=float), np.asarray(tr["coeffs"], dtype=float),
                      np.asarray(data["keypoints"], dtype=float), float(lim["v_max"]), float(lim["a_max"]),
                      math.radians(float(lim["yaw_rate_max_deg"])), float(meas["max_speed"]),
                      float(meas["max_acceleration"]), math.radians(float(meas["max_yaw_rate_deg"])))


def plan_csv(plan: Plan, origin: GeoOrigin | None = None) -> str:
    """The plan.csv text: a header, then one row a sample."""
    traj = plan.trajectory
    t = sample_times(traj)
    pos, vel, acc, yaw = traj.sample(t)
    cols = ["t", "x", "y", "z", "yaw", "vx", "vy", "vz", "ax", "ay", "az"]
    data = np.column_stack([t, pos, yaw, vel, acc])
    nd = [4] + [6] * 10
    dep = plan.depression_at(t)
    if dep is not None:
        cols.append("depression_deg")
        data = np.column_stack([data, np.degrees(dep)])
        nd.append(4)
    if origin is not None:
        cols += ["latitude", "longitude", "altitude_rel"]
        llh = enu_to_geodetic(pos, origin)
        data = np.column_stack([data, llh[:, :2], llh[:, 2] - origin.altitude])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    nd += [9, 9, 3] if origin is not None else []
    for row in data:
        w.writerow([f"{v:.{d}f}" for v, d in zip(row, nd, strict=True)])
    return buf.getvalue()


def _item(command: int, frame: int, params: list[Any], jump_id: int, altitude: float | None) -> dict[str, Any]:
    item: dict[str, Any] = {"autoContinue": True, "command": command, "doJumpId": jump_id, "frame": frame,
                            "params": params, "type": "SimpleItem"}
    if altitude is not None:
        # What QGroundControl writes for a relative-altitude item (AltitudeMode 1 = relative to home).
        item.update({"AMSLAltAboveTerrain": None, "Altitude": altitude, "AltitudeMode": 1})
    return item


def qgc_plan(plan: Plan, origin: GeoOrigin) -> dict[str, Any]:
    """The QGroundControl ``.plan`` object of ``plan`` about the home ``origin`` (module docstring).

    Waypoint params: [hold (s), acceptance radius (m), pass radius (m), yaw
    (deg, compass), latitude, longitude, altitude relative to home (m)].
    """
    kp = plan.keypoints
    llh = enu_to_geodetic(kp[:, :3], origin)
    rel = llh[:, 2] - origin.altitude
    heading = enu_heading_deg(kp[:, 3])
    accept = 2.0 if plan.kind == "survey" else 0.5
    items: list[dict[str, Any]] = []
    roi = plan.roi()
    orbit = plan.kind in ("estimation", "mapping") and roi is not None

    def add(command: int, frame: int, params: list[Any], altitude: float | None) -> None:
        items.append(_item(command, frame, params, len(items) + 1, altitude))

    commanded: float | None = None
    for i in range(len(kp)):
        if orbit and i == 1:  # after the approach: look at the rock for the whole orbit
            assert roi is not None
            r = enu_to_geodetic(roi, origin)
            alt = round(float(r[2] - origin.altitude), 3)
            add(MAV_CMD_DO_SET_ROI_LOCATION, MAV_FRAME_GLOBAL_RELATIVE_ALT,
                [0, 0, 0, 0, round(float(r[0]), 9), round(float(r[1]), 9), alt], alt)
        if plan.gimbal is not None and i >= 1:
            pitch = round(-math.degrees(float(plan.gimbal[i])), 2)
            if commanded is None or abs(pitch - commanded) > 1e-6:
                # before the way point that starts a circle flown at a new depression
                add(MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, MAV_FRAME_MISSION, [pitch, 0, None, None, 0, 0, 0], None)
                commanded = pitch
        alt = round(float(rel[i]), 3)
        add(MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL_RELATIVE_ALT,
            [0, accept, 0, round(float(heading[i]), 2), round(float(llh[i, 0]), 9), round(float(llh[i, 1]), 9), alt],
            alt)
    if orbit:
        add(MAV_CMD_DO_SET_ROI_NONE, MAV_FRAME_MISSION, [0, 0, 0, 0, 0, 0, 0], None)
    v = plan.trajectory.v_max
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "pbrmap",
        "mission": {
            "version": 2,
            "firmwareType": MAV_AUTOPILOT_PX4,
            "vehicleType": MAV_TYPE_QUADROTOR,
            "globalPlanAltitudeMode": 1,
            "cruiseSpeed": v,
            "hoverSpeed": v,
            "items": items,
            "plannedHomePosition": [origin.latitude, origin.longitude, origin.altitude],
        },
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
    }


def path_geojson(plan: Plan, origin: GeoOrigin) -> dict[str, Any]:
    """GeoJSON FeatureCollection: the sampled path as a WGS84 LineString, plus the rock as a Point."""
    t = sample_times(plan.trajectory)
    pos = plan.trajectory.sample(t)[0]
    llh = enu_to_geodetic(pos, origin)
    coords = [[round(float(lon), 9), round(float(lat), 9), round(float(h), 3)] for lat, lon, h in llh]
    features: list[dict[str, Any]] = [{
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": coords},
        "properties": {"kind": plan.kind, "target_id": plan.target_id, "duration_s": plan.duration,
                       "altitude": "ellipsoidal or MSL as the GPS origin, metres"},
    }]
    roi = plan.roi()
    if roi is not None and plan.kind != "survey":
        lat, lon, h = enu_to_geodetic(roi, origin)
        features.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [
            round(float(lon), 9), round(float(lat), 9), round(float(h), 3)]},
            "properties": {"kind": "target", "target_id": plan.target_id}})
    return {"type": "FeatureCollection", "features": features}


def write_plan(folder: str | Path, plan: Plan, origin: GeoOrigin | None = None, stem: str = "plan") -> list[Path]:
    """Write ``<stem>.json``, ``<stem>.csv`` and, with a GPS origin, ``<stem>.plan`` and ``<stem>.geojson``.

    Every file is written atomically; returns the paths written.
    """
    out = Path(folder)
    paths = [out / f"{stem}.json", out / f"{stem}.csv"]
    write_json(paths[0], plan_to_dict(plan, origin))
    write_text(paths[1], plan_csv(plan, origin))
    if origin is not None:
        paths += [out / f"{stem}.plan", out / f"{stem}.geojson"]
        write_json(paths[2], qgc_plan(plan, origin))
        write_json(paths[3], path_geojson(plan, origin))
    return paths
