"""``pbrmap replay`` / ``pbrmap view`` end to end on logs written with pbrmap's LogWriter."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pbrcli.cli import main
from pbrcli.data import Detections, PoseStamped
from pbrcli.geometry.camera import CameraModel
from pbrcli.pipeline.run_folder import load_run

sys.path.insert(0, str(Path(__file__).parent))
import replay_synth as rs  # noqa: E402

FLIGHT = rs.Flight(duration=40.0)
RERUN = Path(sys.executable).with_name("rerun")


def cli(*args: str) -> int:
    try:
        main(list(args))
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


@pytest.fixture(scope="module")
def good_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return rs.write_log(tmp_path_factory.mktemp("logs") / "flight.bag", FLIGHT, "ros1")


def test_replay_finds_the_rock_writes_the_run_and_a_valid_recording(good_log: Path, tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "RUN"
    assert cli("replay", str(good_log), "-o", str(run), "--quiet") == 0
    out = capsys.readouterr().out
    assert "1 converged" in out and "600" not in out.splitlines()[2]  # 400 detection messages
    r = load_run(run)
    assert r.info["T_b_c_source"] == "tf_static" and r.info["camera_source"] == "camera_info"
    assert r.info["log"]["storage"] == "ros1" and len(r.info["log"]["sha256"]) == 64
    assert r.info["gps_origin"] == {"latitude": 34.6115, "longitude": -112.444, "altitude": 1560.0}
    assert r.info["ground_z"] is None  # the flight starts at 8 m: no take-off seen
    assert r.info["summary"]["frames_used"] == 400
    (tg,) = [t for t in r.targets if t["state"] == "converged"]
    assert np.linalg.norm(np.array(tg["centre"]) - rs.ROCK_CENTRE) < 0.5
    assert r.points(tg["id"]).shape == (2000, 3)
    assert r.poses().shape == (int(FLIGHT.duration * FLIGHT.pose_hz) + 1, 8)
    kinds = {e["kind"] for e in r.events()}
    assert {"target_created", "target_state", "target_update", "motion", "plan"} <= kinds
    assert (run / "plans" / str(tg["id"]) / "estimation.json").is_file()
    # the recording loads, and holds the camera, the boxes and the target with its b-cylinder
    if RERUN.is_file():
        done = subprocess.run([str(RERUN), "rrd", "verify", str(run / "recording.rrd")], capture_output=True,
                              text=True, timeout=60)
        assert done.returncode == 0, done.stderr[-500:]
    import rerun as rr

    rows: dict[str, int] = {}
    for chunk in rr.chunk.RrdReader(run / "recording.rrd").stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/world/camera"] >= 400 and rows["/world/vehicle"] == r.poses().shape[0]
    assert rows["/world/camera/image/tracks"] == 400
    assert rows[f"/world/targets/{tg['id']}/points"] >= 6 and rows[f"/world/targets/{tg['id']}/b_cylinder"] >= 1


def bad_extra(w: Any) -> None:
    t0 = 100.0
    w.write_pose(rs.POSE_TOPIC, PoseStamped(t0 + 5.01, np.array([np.nan, 0.0, 8.0]), np.array([0, 0, 0, 1.0])))
    w.write_detections(rs.DET_TOPIC, Detections(t0 + 7.01, np.array([[600.0, 400.0, 700.0, 470.0]]), np.ones(1)))
    w.write_detections(rs.DET_TOPIC, Detections(t0 + 300.0, np.array([[10.0, 10.0, 50.0, 50.0]]), np.ones(1)))
    w.write_camera_info(rs.INFO_TOPIC, t0 - 1.0, CameraModel(K=np.zeros((3, 3)), width=640, height=480))


def test_bad_input_is_counted_reported_and_the_replay_goes_on(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    log = rs.write_log(tmp_path / "bad.bag", FLIGHT, "ros1", images_every=20, image_size=(320, 240),
                       extra=bad_extra)
    run = tmp_path / "RUN"
    assert cli("replay", str(log), "-o", str(run), "--images", "-q") == 0
    out = capsys.readouterr().out
    s = load_run(run).info["summary"]
    assert s["frames_skipped"] == {"after_poses": 1}  # the detection stamped after the pose stream
    assert s["boxes_dropped"] == {"outside_image": 1}
    bad = s["bad_messages"]
    assert sorted(k.split(":")[0] for k in bad) == ["camera_info", "pose"] and set(bad.values()) == {1}
    assert "not finite" in next(k for k in bad if k.startswith("pose"))
    assert s["images"] == 20 and s["images_bad_size"] == 20
    assert s["targets_by_state"]["converged"] == 1  # everything else still worked
    events = list(load_run(run).events())
    assert sum(e["kind"] == "bad_message" for e in events) == 22  # camera info, pose, 20 images
    assert sum(e["kind"] == "frame_skipped" for e in events) == 2  # after_poses, box_outside_image
    assert "1 after poses" in out and "1 outside image" in out and "20 of the wrong size" in out


def test_a_log_without_camera_info_uses_the_configured_camera(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    log = rs.write_log(tmp_path / "noinfo.mcap", rs.Flight(duration=30.0), "ros2-mcap", camera_info=False)
    run = tmp_path / "RUN"
    assert cli("replay", str(log), "-o", str(run), "-q", "--no-recording") == 0
    out = capsys.readouterr().out
    r = load_run(run)
    assert r.info["camera_source"] == "config" and r.info["log"]["storage"] in ("ros2-mcap", "mcap")
    assert r.info["T_b_c_source"] == "config"  # no camera frame to chain /tf_static from
    assert "warning: no valid CameraInfo" in out
    assert any(e["kind"] == "log_warning" for e in r.events())
    assert not (run / "recording.rrd").exists()
    assert r.info["summary"]["frames_used"] == 300


@pytest.mark.parametrize(("missing", "word"), [("poses", "pose"), ("detections", "detections")])
def test_a_log_with_nothing_usable_exits_1_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                         missing: str, word: str) -> None:
    log = rs.write_log(tmp_path / "x.bag", rs.Flight(duration=5.0), "ros1", **{missing: False})
    assert cli("replay", str(log), "-o", str(tmp_path / "RUN"), "-q") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "nothing usable" in err[0] and word in err[0] and str(log) in err[0]
    assert not (tmp_path / "RUN").exists()


def test_bad_topic_option_is_a_usage_error(good_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli("replay", str(good_log), "-o", str(tmp_path / "RUN"), "--topic", "pose") == 2
    assert cli("replay", str(good_log), "-o", str(tmp_path / "RUN"), "--topic", "pose=/nope") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "/nope" in err[1]


def test_view_without_a_display_says_how_to_open(good_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "RUN"
    assert cli("replay", str(good_log), "-o", str(run), "-q", "--set", "points.m=200") == 0
    capsys.readouterr()
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert cli("view", str(run)) == 0
    out = capsys.readouterr().out
    assert f"rerun {run / 'recording.rrd'}" in out and "no display" in out
    assert cli("view", str(tmp_path / "nothing")) == 1
    info = json.loads((run / "run.json").read_text())
    assert info["seed"] == 0


def test_view_with_a_display_starts_the_viewer_on_the_recording(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    import pbrcli.cli.view as view

    run = tmp_path / "RUN"
    run.mkdir()
    (run / "recording.rrd").write_bytes(b"x")
    fake = tmp_path / "rerun"
    seen = tmp_path / "argv.txt"
    fake.write_text(f"#!/bin/sh\necho \"$@\" > {seen}\n")
    fake.chmod(0o755)
    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setattr(view, "rerun_executable", lambda: str(fake))
    assert cli("view", str(run)) == 0
    assert seen.read_text().strip() == str(run / "recording.rrd")
    assert "opening" in capsys.readouterr().out


def test_same_log_config_and_seed_give_byte_identical_runs(good_log: Path, tmp_path: Path) -> None:
    for name in ("a", "b"):
        assert cli("replay", str(good_log), "-o", str(tmp_path / name), "-q", "--no-recording",
                   "--set", "points.m=500", "--seed", "3") == 0
    for f in ("targets.json", "events.jsonl", "run.json", "poses.npy", "config.toml"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    assert load_run(tmp_path / "a").info["seed"] == 3


def test_replay_with_an_onnx_detector_on_the_logged_images(tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("onnx")
    from test_detector import constant_model

    # one candidate at the centre of the 64 x 64 input: an 80 x 80 px box in the 640 x 480 image
    cand = np.zeros((1, 20, 6))  # YOLOv5 layout: cx, cy, w, h, objectness, p(pbr); the rest score 0
    cand[0, 0] = [32.0, 32.0, 8.0, 8.0, 0.9, 0.9]
    model = constant_model(tmp_path / "det.onnx", cand)
    log = rs.write_log(tmp_path / "img.bag", rs.Flight(duration=15.0), "ros1", images_every=1, compressed=True,
                       detections=False)
    run = tmp_path / "RUN"
    assert cli("replay", str(log), "-o", str(run), "-q", "--images", "--detector", str(model),
               "--detector-input", "64") == 0
    r = load_run(run)
    s = r.info["summary"]
    assert s["detection_messages"] == 150 and s["frames_used"] == 150 and s["boxes_used"] == 150
    assert r.info["detector"] == str(model)
    assert r.targets and r.targets[0]["observations"][0]["box"] == pytest.approx([280.0, 200.0, 360.0, 280.0])
    import rerun as rr

    rows: dict[str, int] = {}
    for chunk in rr.chunk.RrdReader(run / "recording.rrd").stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/world/camera/image"] == 150  # --images: every image is in the recording
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    capsys.readouterr()
    assert cli("replay", str(log), "-o", str(tmp_path / "RUN2"), "-q", "--detector", str(junk)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(junk) in err[0]
