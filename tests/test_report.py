"""pbrmap report on hand-made RUN folders: files, numbers, bad input."""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from analysis_shapes import box
from report_run import SEVEN, FakePbr, make_run

from pbrcli.cli import main
from pbrcli.report.build import build_report


@pytest.fixture(scope="module")
def report_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = make_run(tmp_path_factory.mktemp("rep") / "run", SEVEN[:3])
    build_report(run, surface="convex_hull")
    return run


def rows(run: Path) -> list[dict[str, str]]:
    with open(run / "report" / "pbrs.csv", encoding="utf-8") as fh:
        return list(csv.DictReader(fh))


def test_report_files_and_numbers(report_run: Path) -> None:
    out = report_run / "report"
    for name in ("index.html", "pbrs.csv", "pbrs.geojson", "fragility.json"):
        assert (out / name).is_file()
    r = {int(x["id"]): x for x in rows(report_run)}
    assert sorted(r) == [1, 2, 3]  # the deregistered targets are on the map, not in the table
    assert float(r[1]["alpha_deg"]) == pytest.approx(18.43, abs=0.5)  # the 0.5 x 0.5 x 1.5 m box
    assert float(r[1]["volume_m3"]) == pytest.approx(0.375, rel=0.03)
    assert float(r[1]["mass_kg"]) == pytest.approx(0.375 * 2700, rel=0.03)
    assert float(r[2]["alpha_deg"]) == pytest.approx(math.degrees(math.atan(0.3 / 0.5)), abs=0.7)
    assert float(r[1]["toppling_acceleration_g"]) == pytest.approx(math.tan(math.radians(float(r[1]["alpha_deg"]))),
                                                                   abs=1e-3)
    assert r[1]["n_frames"] == "40" and r[1]["completeness"] == "0.93"
    assert r[1]["contact_tolerance_m"] == "0.03"
    # Position is where the rock stands (x, y as placed), and georeferenced near the origin.
    assert float(r[1]["x_m"]) == pytest.approx(10.0, abs=0.02) and float(r[1]["y_m"]) == pytest.approx(12.0, abs=0.02)
    assert float(r[1]["latitude_deg"]) == pytest.approx(34.6 + 12.0 / 111_000, abs=2e-6)
    # Links are relative to report/ and point at real files.
    for x in r.values():
        for col in ("dense_ply", "compact_ply", "compact_laz"):
            assert (out / x[col]).resolve().is_file()


def test_geojson_is_wgs84_points(report_run: Path) -> None:
    gj = json.loads((report_run / "report" / "pbrs.geojson").read_text())
    assert gj["type"] == "FeatureCollection" and "WGS84" in gj["pbrmap_coordinates"]
    points = [f for f in gj["features"] if f["geometry"]["type"] == "Point"]
    assert len(points) == 3
    lon, lat, _ = points[0]["geometry"]["coordinates"]
    assert lat == pytest.approx(34.6, abs=0.01) and lon == pytest.approx(-112.4, abs=0.01)
    assert any(f["geometry"]["type"] == "LineString" for f in gj["features"])


def test_html_is_self_contained(report_run: Path) -> None:
    html = (report_run / "report" / "index.html").read_text(encoding="utf-8")
    assert "<script" not in html
    assert not re.search(r"(src|href)=\"(https?:)?//", html)  # nothing to fetch
    srcs = re.findall(r"<img src=\"([^\"]+)\"", html)
    assert len(srcs) >= 2 + 3 * 4 and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "contact tolerance" in html and "0.030 m" in html
    for tid in (1, 2, 3, 100, 101):  # every target is named (map labels are in the figure; table/cards here)
        assert tid > 99 or f'id="pbr-{tid}"' in html
    assert "numpy" in html and "[analysis]" in html  # software versions and config.toml appendix


def test_run_without_reconstructions_reports_what_replay_found(tmp_path: Path) -> None:
    pbrs = tuple(FakePbr(p.id, p.vertices, p.xy, reconstructed=False) for p in SEVEN[:2])
    run = make_run(tmp_path / "run", pbrs, gps=False)
    summary = build_report(run)
    assert summary.n_pbrs == 2 and summary.n_analysed == 0 and not summary.georeferenced
    r = rows(run)
    assert all(x["status"] == "not reconstructed" and x["alpha_deg"] == "" for x in r)
    assert all("reconstruct" in x["reason"] for x in r)
    html = (run / "report" / "index.html").read_text(encoding="utf-8")
    assert html.count("not reconstructed") >= 2 and "not georeferenced" in html
    assert html.count("tracked 3D points from replay") == 2  # what replay found, drawn
    gj = json.loads((run / "report" / "pbrs.geojson").read_text())
    assert "local ENU" in gj["pbrmap_coordinates"]
    assert gj["features"][0]["geometry"]["coordinates"][:2] == pytest.approx([SEVEN[0].xy[0], SEVEN[0].xy[1]])


def test_sparse_cloud_is_reported_not_guessed(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", (FakePbr(1, box(0.5, 0.5, 1.5), (5.0, 5.0)),), spacing=0.25)
    build_report(run, surface="convex_hull")
    (x,) = rows(run)
    assert x["status"] == "too sparse" and x["alpha_deg"] == "" and x["volume_m3"] == ""
    assert "too sparse" in (run / "report" / "index.html").read_text(encoding="utf-8")


def test_cli_report_and_other_format_version(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             report_run: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(report_run, run)
    main(["report", str(run), "-q", "--surface", "convex_hull", "--set", "analysis.contact_tolerance=0.04"])
    out = capsys.readouterr().out
    assert "report:" in out and str(run / "report" / "index.html") in out and "0.04 m" in out
    assert rows(run)[0]["contact_tolerance_m"] == "0.04"
    info = json.loads((run / "run.json").read_text())
    info["format_version"] = 2
    (run / "run.json").write_text(json.dumps(info))
    with pytest.raises(SystemExit) as exc:
        main(["report", str(run), "-q"])
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert "format_version 2" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_report_is_reproducible(report_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(report_run, run)
    build_report(run, surface="convex_hull")
    for name in ("pbrs.csv", "pbrs.geojson", "fragility.json"):
        assert (run / "report" / name).read_bytes() == (report_run / "report" / name).read_bytes()


def test_fragility_json_has_outline_and_direction_curve(report_run: Path) -> None:
    data = json.loads((report_run / "report" / "fragility.json").read_text())
    p = data["pbrs"][0]
    outline = np.asarray(p["contact_outline"])
    assert outline.shape[1] == 2 and len(outline) >= 4
    assert np.ptp(outline, axis=0) == pytest.approx([0.5, 0.5], abs=0.03)
    assert len(p["alpha_by_direction"]["alpha_rad"]) == 72


def test_failed_reconstruction_gives_its_reason(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", SEVEN[:1], gps=False)
    meta = run / "reconstructions" / "1" / "reconstruction.json"
    meta.write_text(json.dumps({"status": "failed", "reason": "too few usable frames: 2 < 5"}))
    build_report(run, surface="convex_hull")
    (x,) = rows(run)
    assert x["status"] == "not reconstructed" and x["reason"] == "too few usable frames: 2 < 5"
    assert x["alpha_deg"] == ""


def test_run_with_no_pbr_and_missing_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = make_run(tmp_path / "run", ())
    summary = build_report(run)
    assert summary.n_pbrs == 0 and summary.n_targets == 2
    html = (run / "report" / "index.html").read_text(encoding="utf-8")
    assert "no PBR to report" in html
    assert rows(run) == []
    with pytest.raises(SystemExit) as exc:
        main(["report", str(tmp_path / "nowhere"), "-q"])
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert "nowhere" in err and len(err.strip().splitlines()) == 1


def test_a_cloud_too_big_for_memory_is_analysed_at_a_coarser_voxel(tmp_path: Path) -> None:
    """A 10 m b-cylinder gave 9.3 million points and an analysis killed at 19 GB: the report thins such a
    cloud to a voxel that leaves at most the cap, and says so; a cloud under the cap keeps 1 cm."""
    from pbrcli.io.clouds import Cloud, write_ply
    from pbrcli.report.inputs import Reconstruction, load_cloud

    g = np.arange(0.0, 2.0, 0.004)
    x, y = np.meshgrid(g, g)
    plane = np.stack([x.ravel(), y.ravel(), 0.1 * x.ravel()], axis=1)  # 250 000 points, 4 mm apart
    write_ply(tmp_path / "dense.ply", Cloud(plane, np.zeros((len(plane), 3), dtype=np.uint8)))
    rec = Reconstruction(tmp_path, {"dense.ply": "dense.ply"}, {}, "reconstructed", "")
    fine, v_fine = load_cloud(rec, 0.01)
    assert v_fine == 0.01 and 38_000 < len(fine) < 45_000  # (2 m / 1 cm)^2, a little more on the slope
    coarse, v_coarse = load_cloud(rec, 0.01, max_points=5_000)
    assert len(coarse) <= 5_000 and len(coarse) > 2_500  # not thinned far more than needed
    assert 0.025 < v_coarse < 0.04
