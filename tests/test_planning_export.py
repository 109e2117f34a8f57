"""Plan files: plan.json (exact trajectory round trip), plan.csv, QGroundControl .plan and GeoJSON."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from pbrcli.config import MotionConfig
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.geo import GeoOrigin, geodetic_to_enu
from pbrcli.planning.bcylinder import BCylinder
from pbrcli.planning.export import enu_heading_deg, qgc_plan, trajectory_from_dict, write_plan
from pbrcli.planning.plans import plan_estimation, plan_mapping, plan_survey

ORIGIN = GeoOrigin(34.6, -112.4, 1600.0)
CYL = BCylinder((5.0, -3.0), 0.0, 3.0, 1.2)

# Keys QGroundControl's Plan File Format documents (dev guide, file_formats/plan).
TOP_KEYS = {"fileType", "version", "groundStation", "mission", "geoFence", "rallyPoints"}
MISSION_KEYS = {"version", "firmwareType", "vehicleType", "cruiseSpeed", "hoverSpeed", "items", "plannedHomePosition"}
ITEM_KEYS = {"autoContinue", "command", "doJumpId", "frame", "params", "type"}


@pytest.fixture(scope="module")
def mapping_plan():  # type: ignore[no-untyped-def]
    return plan_mapping(CYL, [18.5, -3.0, 15.0], MotionConfig(), math.radians(60), math.radians(46.8), target_id=7,
                        ground_z=0.0)


def test_heading_convention() -> None:
    # ENU yaw 0 = east = compass 90; yaw pi/2 = north = 0; yaw pi = west = 270.
    assert enu_heading_deg(np.array([0.0, math.pi / 2, math.pi, -math.pi / 2])) == pytest.approx([90, 0, 270, 180])


def test_qgc_plan_structure(mapping_plan, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    paths = write_plan(tmp_path, mapping_plan, ORIGIN)
    assert [p.name for p in paths] == ["plan.json", "plan.csv", "plan.plan", "plan.geojson"]
    doc = json.loads((tmp_path / "plan.plan").read_text())
    assert TOP_KEYS <= set(doc)
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    m = doc["mission"]
    assert MISSION_KEYS <= set(m) and m["version"] == 2
    assert m["plannedHomePosition"] == [34.6, -112.4, 1600.0]
    assert doc["geoFence"] == {"circles": [], "polygons": [], "version": 2}
    assert doc["rallyPoints"] == {"points": [], "version": 2}
    items = m["items"]
    for i, it in enumerate(items):
        assert ITEM_KEYS <= set(it) and it["type"] == "SimpleItem" and it["doJumpId"] == i + 1
        assert len(it["params"]) == 7 and it["autoContinue"] is True
    cmds = [it["command"] for it in items]
    # approach waypoint, ROI on the rock, the orbit's waypoints, ROI off; a gimbal
    # command (1000) before the base circle and before the first circle at the mapping depression.
    assert cmds[0] == 16 and cmds[1] == 195 and cmds[-1] == 197
    gimbal = [i for i, c in enumerate(cmds) if c == 1000]
    assert [items[i]["params"][0] for i in gimbal] == [-15.0, -45.0]
    assert all(cmds[i + 1] == 16 for i in gimbal)
    w = MotionConfig().waypoints_per_circle
    # the second command comes after the base circle's way points: before the first authors' circle
    assert gimbal == [2, 2 + 1 + w]
    rest = [c for i, c in enumerate(cmds[2:-1]) if i + 2 not in gimbal]
    assert rest == [16] * (len(mapping_plan.keypoints) - 1)
    wps = [it for it in items if it["command"] == 16]
    assert all(it["frame"] == 3 for it in wps)
    # Waypoints convert back to the key points (lat, lon, relative altitude -> ENU).
    lat = np.array([it["params"][4] for it in wps])
    lon = np.array([it["params"][5] for it in wps])
    rel = np.array([it["params"][6] for it in wps])
    enu = geodetic_to_enu(lat, lon, rel + ORIGIN.altitude, ORIGIN)
    assert np.abs(enu - mapping_plan.keypoints[:, :3]).max() < 0.01
    heading = np.array([it["params"][3] for it in wps])
    assert heading == pytest.approx(enu_heading_deg(mapping_plan.keypoints[:, 3]), abs=0.01)
    # The ROI is the b-cylinder's centre.
    roi = items[1]["params"]
    r = geodetic_to_enu(roi[4], roi[5], roi[6] + ORIGIN.altitude, ORIGIN)
    assert np.allclose(r, [5.0, -3.0, 1.5], atol=0.01)


def test_plan_json_round_trips_the_trajectory(mapping_plan, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    write_plan(tmp_path, mapping_plan, None)
    assert not (tmp_path / "plan.plan").exists()
    data = json.loads((tmp_path / "plan.json").read_text())
    assert data["kind"] == "mapping" and data["target_id"] == 7
    assert data["coverage"]["side"] == 1.0 and data["b_cylinder"] == CYL.to_dict()
    tr = trajectory_from_dict(data)
    t = np.linspace(0, tr.duration, 77)
    assert np.allclose(tr.derivative(t), mapping_plan.trajectory.derivative(t))
    s = data["samples"]
    assert s["interval"] == pytest.approx(0.1) and s["t"][-1] == pytest.approx(tr.duration, abs=1e-4)
    rows = list(csv.DictReader((tmp_path / "plan.csv").open()))
    assert len(rows) == len(s["t"])
    assert float(rows[-1]["x"]) == pytest.approx(s["x"][-1], abs=1e-5)


def test_geojson_path_is_wgs84_lon_lat(mapping_plan, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    write_plan(tmp_path, mapping_plan, ORIGIN)
    gj = json.loads((tmp_path / "plan.geojson").read_text())
    line, point = gj["features"]
    assert line["geometry"]["type"] == "LineString" and point["geometry"]["type"] == "Point"
    lon, lat, _ = np.array(line["geometry"]["coordinates"]).T
    assert np.all(np.abs(lat - 34.6) < 0.001) and np.all(np.abs(lon + 112.4) < 0.001)


def test_estimation_and_survey_export(tmp_path: Path) -> None:
    est = plan_estimation([0, 0, 1], [14, 0, 15], MotionConfig(), target_id=2)
    doc = qgc_plan(est, ORIGIN)
    assert [it["command"] for it in doc["mission"]["items"]][1] == 195
    cam = CameraModel.from_fov(640, 480, 60)
    sv = plan_survey([[0, 0], [100, 0], [100, 50], [0, 50]], 15.0, MotionConfig(), cam, math.radians(60))
    doc = qgc_plan(sv, ORIGIN)
    assert {it["command"] for it in doc["mission"]["items"]} == {16}
    write_plan(tmp_path, sv, ORIGIN)
    assert json.loads((tmp_path / "plan.json").read_text())["survey"]["spacing"] == pytest.approx(11.2, abs=0.01)
