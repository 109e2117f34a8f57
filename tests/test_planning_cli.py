"""`pbrmap plan`: target files, RUN targets, surveys, and bad input refused with one line and nothing written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pbrcli", "plan", *args], capture_output=True, text=True,
                          timeout=120, cwd=cwd)


def write(path: Path, obj: object) -> Path:
    path.write_text(json.dumps(obj))
    return path


def test_b_cylinder_file_mapping_with_origin(tmp_path: Path) -> None:
    t = write(tmp_path / "rock.json", {"b_cylinder": {"centre": [5, 5], "z_min": 0, "z_max": 3, "radius": 1.2}})
    out = run(str(t), "-o", str(tmp_path / "out"), "--origin", "34.6,-112.4,1600")
    assert out.returncode == 0, out.stderr
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == ["plan.csv", "plan.geojson", "plan.json", "plan.plan"]
    data = json.loads((tmp_path / "out" / "plan.json").read_text())
    assert data["kind"] == "mapping" and data["coverage"]["side"] == 1.0
    assert "coverage: side 100.0%" in out.stdout


def test_points_file_and_estimation_kind(tmp_path: Path) -> None:
    pts = np.random.default_rng(0).normal([3, 4, 1], 0.3, (500, 3)).tolist()
    t = write(tmp_path / "pts.json", {"points": pts})
    out = run(str(t), "--kind", "estimation", "--start", "20,4,15")
    assert out.returncode == 0, out.stderr
    data = json.loads((tmp_path / "plans" / "pts" / "estimation" / "plan.json").read_text())
    kp = np.array(data["keypoints"])
    assert np.allclose(kp[0, :3], [20, 4, 15])
    c = np.mean(pts, axis=0)
    assert np.allclose(np.hypot(kp[1:, 0] - c[0], kp[1:, 1] - c[1]), 15 - c[2], atol=1e-5)
    assert "no GPS origin" in out.stdout


def test_run_targets_json_uses_run_origin(tmp_path: Path) -> None:
    run_dir = tmp_path / "RUN"
    run_dir.mkdir()
    write(run_dir / "run.json", {"gps_origin": {"latitude": 34.6, "longitude": -112.4, "altitude": 1600.0}})
    targets = {"format_version": 1, "targets": [
        {"id": 1, "state": "deregistered", "centre": [0, 0, 1], "b_cylinder": None},
        {"id": 3, "state": "converged", "centre": [10, 0, 1],
         "b_cylinder": {"centre": [10, 0], "z_min": 0, "z_max": 2, "radius": 1}}]}
    t = write(run_dir / "targets.json", targets)
    out = run(str(t))
    assert out.returncode == 1 and "--id" in out.stderr
    out = run(str(t), "--id", "3")
    assert out.returncode == 0, out.stderr
    assert (run_dir / "plans" / "3" / "mapping" / "plan.plan").is_file()
    out = run(str(t), "--id", "1")  # no b-cylinder: estimation
    assert out.returncode == 0, out.stderr
    assert (run_dir / "plans" / "1" / "estimation" / "plan.json").is_file()


def test_survey_geojson(tmp_path: Path) -> None:
    lat0, lon0 = 34.6, -112.4
    d = 0.001  # ~111 m north, ~91 m east
    ring = [[lon0, lat0], [lon0 + d, lat0], [lon0 + d, lat0 + d], [lon0, lat0 + d], [lon0, lat0]]
    r = write(tmp_path / "area.geojson", {"type": "Feature", "properties": {},
                                           "geometry": {"type": "Polygon", "coordinates": [ring]}})
    out = run("survey", str(r), "--altitude", "20")
    assert out.returncode == 0, out.stderr
    data = json.loads((tmp_path / "plans" / "survey" / "plan.json").read_text())
    assert data["gps_origin"]["latitude"] == lat0
    kp = np.array(data["keypoints"])
    assert np.allclose(kp[:, 2], 20.0)
    assert kp[:, 0].min() >= -1e-6 and kp[:, 0].max() <= 91.5 and kp[:, 1].max() <= 111.5


@pytest.mark.parametrize("content,args,needle", [
    ({"b_cylinder": {"centre": [0, 0], "z_min": 0, "z_max": 1, "radius": -1}}, [], "radius"),
    ({"b_cylinder": {"centre": [0, 0], "z_min": 2, "z_max": 1, "radius": 1}}, [], "height"),
    ({"b_cylinder": {"centre": [0, 0], "z_min": 0}}, [], "lacks"),
    ({"nothing": 1}, [], "none of"),
    ({"b_cylinder": {"centre": [0, 0], "z_min": 0, "z_max": 1, "radius": 1}}, ["--origin", "12,200,0"], "longitude"),
    ({"b_cylinder": {"centre": [0, 0], "z_min": 0, "z_max": 1, "radius": 1}}, ["--set", "motion.v_max=0"], "v_max"),
])
def test_bad_target_input_one_line_nothing_written(tmp_path: Path, content: object, args: list[str],
                                                   needle: str) -> None:
    t = write(tmp_path / "bad.json", content)
    out = run(str(t), "-o", str(tmp_path / "out"), *args)
    assert out.returncode in (1, 2)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in out.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("poly", [[[0, 0], [10, 10]], [[0, 0], [10, 10], [10, 0], [0, 10]]])
def test_bad_region_refused(tmp_path: Path, poly: list[list[float]]) -> None:
    r = write(tmp_path / "r.json", {"polygon": poly})
    out = run("survey", str(r), "-o", str(tmp_path / "out"))
    assert out.returncode == 1
    assert len(out.stderr.strip().splitlines()) == 1 and "polygon" in out.stderr
    assert not (tmp_path / "out").exists()


def test_not_json_refused(tmp_path: Path) -> None:
    (tmp_path / "x.json").write_text("{oops")
    out = run(str(tmp_path / "x.json"))
    assert out.returncode == 1 and "not valid JSON" in out.stderr


def test_target_above_search_altitude_needs_a_start(tmp_path: Path) -> None:
    t = write(tmp_path / "hill.json", {"b_cylinder": {"centre": [0, 0], "z_min": 30, "z_max": 32, "radius": 1}})
    out = run(str(t), "-o", str(tmp_path / "out"))
    assert out.returncode == 2 and "--start" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()
    out = run(str(t), "-o", str(tmp_path / "out"), "--start", "20,0,45")
    assert out.returncode == 0, out.stderr
    assert json.loads((tmp_path / "out" / "plan.json").read_text())["kind"] == "mapping"


def test_mapping_plan_has_the_base_circle_where_the_ground_is_known(tmp_path: Path) -> None:
    cyl = {"centre": [10, 0], "z_min": 0, "z_max": 2, "radius": 1}
    plain = write(tmp_path / "rock.json", {"b_cylinder": cyl})
    with_ground = write(tmp_path / "rock_g.json", {"b_cylinder": cyl, "ground_z": -0.5})
    circles = {}
    for name, target, extra in (("plain", plain, []), ("given", plain, ["--ground-z", "-0.5"]),
                                ("file", with_ground, [])):
        out = run(str(target), "-o", str(tmp_path / name), *extra)
        assert out.returncode == 0, out.stderr
        assert ("no base circle" in out.stdout) == (name == "plain")
        data = json.loads((tmp_path / name / "plan.json").read_text())
        circles[name] = (data["n_circles"], round(data["keypoints"][1][2], 3))
    assert circles["given"] == circles["file"]
    assert circles["given"][0] == circles["plain"][0] + 1
    assert circles["given"][1] == 1.0  # the base circle: z_min + 1 m, above -0.5 + 0.8
