"""``pbrmap reconstruct`` end to end: a synthetic log and RUN folder, parallel workers, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pbrcli.cli import main
from pbrcli.config import Config, ReconstructionConfig, config_to_toml
from pbrcli.data import Image, PoseStamped
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import invert, make_transform, matrix_to_quat
from pbrcli.io.atomic import write_json
from pbrcli.io.clouds import read_laz, read_ply
from pbrcli.reconstruction.run import reconstruct_run
from pbrcli.reconstruction.synthetic import (
    Renderer,
    circle_poses,
    make_scene,
    perturb,
    smooth_pose_error,
)

W, H = 160, 120
RATE = 5.0  # frames per second


def make_run(tmp: Path, *, depth_encoding: str | None = None, with_depth: bool = True,
             depth_offset: float = 0.0, n_per_circle: int = 10, events: bool = True,
             second_target: bool = True, size: tuple[int, int] = (W, H), fmt: str = "ros1",
             compressed: bool = False) -> Path:
    """A ROS 1 bag of one mapping pass around a synthetic rock, and the RUN folder replay would write."""
    from pbrcli.io.writer import LogWriter

    cfg = Config()
    scene = make_scene(np.random.default_rng(0))
    cam = CameraModel.from_fov(size[0], size[1], 70)
    T_b_c = make_transform(cfg.camera.extrinsic_translation, cfg.camera.extrinsic_quaternion)
    truth = circle_poses(np.zeros(2), 2.1, (1.2, 2.0), n_per_circle, 0.3)
    logged = perturb(truth, smooth_pose_error(len(truth), np.random.default_rng(1), 0.1, 0.3))
    renderer = Renderer(scene, cam)
    t0 = 100.0
    stamps = t0 + np.arange(len(truth)) / RATE
    log = tmp / {"ros1": "flight.bag", "mcap": "flight.mcap"}.get(fmt, "flight_bag")
    pose_rows = []
    with LogWriter(log, fmt) as w:
        w.write_camera_info("/camera/color/camera_info", t0, cam)
        # Poses at 4x the frame rate, interpolated between frames (the body pose is T_w_c @ T_c_b).
        for k in range(len(truth) - 1):
            for a in np.linspace(0, 1, 4, endpoint=False):
                from pbrcli.geometry.interpolate import slerp

                T0, T1 = logged[k] @ invert(T_b_c), logged[k + 1] @ invert(T_b_c)
                q = slerp(matrix_to_quat(T0[:3, :3]), matrix_to_quat(T1[:3, :3]), a)
                p = (1 - a) * T0[:3, 3] + a * T1[:3, 3]
                t = stamps[k] + a / RATE
                w.write_pose("/mavros/local_position/pose", PoseStamped(t, p, q, "map"))
                pose_rows.append([t, *p, *q])
        Tl = logged[-1] @ invert(T_b_c)
        w.write_pose("/mavros/local_position/pose", PoseStamped(stamps[-1], Tl[:3, 3], matrix_to_quat(Tl[:3, :3])))
        pose_rows.append([stamps[-1], *Tl[:3, 3], *matrix_to_quat(Tl[:3, :3])])
        for k, T in enumerate(truth):
            c, d = renderer.render(T)
            w.write_image("/camera/color/image_raw", Image(stamps[k], c, False, "camera"), compressed=compressed,
                          compression_format="png")
            if with_depth:
                dimg = Image(stamps[k] + depth_offset, d, True, "camera")
                w.write_image("/camera/depth/image_raw", dimg, encoding=depth_encoding or "32FC1",
                              compressed=compressed)
    run = tmp / "RUN"
    run.mkdir()
    np.save(run / "poses.npy", np.asarray(pose_rows, dtype=np.float64))
    (run / "config.toml").write_text(config_to_toml(cfg))
    roles = {"pose": "/mavros/local_position/pose", "camera_info": "/camera/color/camera_info",
             "color": "/camera/color/image_raw", "depth": "/camera/depth/image_raw" if with_depth else None}
    write_json(run / "run.json", {
        "format_version": 1, "log": {"paths": [str(log)], "storage": fmt}, "roles": roles,
        "camera": {"K": cam.K.tolist(), "distortion": [0.0] * 5, "width": size[0], "height": size[1], "frame_id": "camera"},
        "T_b_c": T_b_c.tolist(), "T_b_c_source": "config", "start": t0, "end": float(stamps[-1])})
    bcyl = {"centre": [0.0, 0.0], "z_min": 0.0, "z_max": 0.9, "radius": 0.65}
    targets = [{"id": 1, "state": "converged", "states": [{"t": t0 - 5, "state": "converged"}],
                "b_cylinder": bcyl, "points_file": "points/1.npy"}]
    if second_target:  # converged far away: no frame sees it
        targets.append({"id": 2, "state": "converged", "states": [], "points_file": "points/2.npy",
                        "b_cylinder": {"centre": [50.0, 50.0], "z_min": 0.0, "z_max": 1.0, "radius": 0.5}})
    targets.append({"id": 3, "state": "tracking", "states": [], "b_cylinder": None})
    write_json(run / "targets.json", {"format_version": 1, "targets": targets})
    ev = []
    if events:
        ev = [{"t": t0 - 5, "kind": "motion", "from": "estimation", "to": "mapping", "target": 1, "reason": "converged"},
              {"t": float(stamps[-1]) + 0.1, "kind": "motion", "from": "mapping", "to": "search", "target": None,
               "reason": "mapping done"}]
    (run / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in ev))
    (run / "points").mkdir()
    return run


@pytest.fixture(scope="module")
def good_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_run(tmp_path_factory.mktemp("good"))


def test_reconstruct_run_end_to_end(good_run: Path) -> None:
    cfg = Config()
    outcomes = reconstruct_run(good_run, cfg, n_jobs=2, progress=False)
    by_id = {o.target_id: o for o in outcomes}
    assert set(by_id) == {1, 2}  # the tracking target is not considered
    assert by_id[1].status == "ok", by_id[1].reason
    assert by_id[2].status == "failed" and "too few usable frames: 0" in (by_id[2].reason or "")
    out = good_run / "reconstructions" / "1"
    rep = json.loads((out / "reconstruction.json").read_text())
    assert rep["status"] == "ok" and rep["method"] == "rgbd" and rep["selection"] == "mapping_pass"
    assert rep["frames"]["paired"] == 20 and rep["frames"]["unpaired_color"] == 0
    assert rep["frames_used"] == 20
    assert len(rep["pose_corrections"]["per_frame"]) == 20
    assert rep["pose_corrections"]["translation_max_m"] > 0.0
    dense, compact, laz = read_ply(out / "dense.ply"), read_ply(out / "compact.ply"), read_laz(out / "compact.laz")
    assert len(dense) == rep["points"]["dense"] > 5000
    assert len(compact) == len(laz) == rep["points"]["compact"] > 200
    assert np.abs(laz.points - compact.points).max() < 1e-4
    # Cropped to the enlarged b-cylinder, and the terrain around the base is kept.
    r = np.hypot(dense.points[:, 0], dense.points[:, 1])
    assert r.max() <= 0.65 + 0.5 + 1e-6
    assert np.sum(np.abs(dense.points[:, 2]) < 0.02) > 1000
    assert (out / "cloud.rrd").stat().st_size > 1000
    # The RUN: points replaced by the compact cloud, state mapped, event added.
    pts = np.load(good_run / "points" / "1.npy")
    assert pts.dtype == np.float32 and pts.shape == (len(compact), 3)
    targets = {t["id"]: t for t in json.loads((good_run / "targets.json").read_text())["targets"]}
    assert targets[1]["state"] == "mapped" and targets[1]["states"][-1]["state"] == "mapped"
    assert targets[2]["state"] == "converged"
    events = [json.loads(x) for x in (good_run / "events.jsonl").read_text().splitlines()]
    assert [e["kind"] for e in events] == ["motion", "target_state", "motion"]
    assert events[1]["to"] == "mapped" and events[1]["id"] == 1
    failed = json.loads((good_run / "reconstructions" / "2" / "reconstruction.json").read_text())
    assert failed["status"] == "failed" and failed["reason"]
    assert not list(good_run.rglob("*.tmp-pbrmap"))

    # A second run skips the complete target and retries the failed one.
    again = {o.target_id: o for o in reconstruct_run(good_run, cfg, n_jobs=1, progress=False)}
    assert again[1].status == "skipped" and again[2].status == "failed"


def test_two_reconstructions_are_identical_bit_for_bit(tmp_path: Path) -> None:
    """Pinned workers (the default): two runs, one worker or two, give the same files byte for byte.

    Without the pinning Open3D's multi-threaded reductions make every run
    differ (measured on this RUN: three in-process runs, three different
    dense clouds).
    """
    import shutil

    (tmp_path / "a").mkdir()
    run = make_run(tmp_path / "a")
    twin = Path(shutil.copytree(run.parent, tmp_path / "b")) / run.name
    reconstruct_run(run, Config(), n_jobs=1, progress=False)
    reconstruct_run(twin, Config(), n_jobs=2, progress=False)
    for name in ("dense.ply", "compact.ply", "compact.laz"):
        assert (run / "reconstructions/1" / name).read_bytes() == (twin / "reconstructions/1" / name).read_bytes(), name
    reports = [json.loads((r / "reconstructions/1/reconstruction.json").read_text()) for r in (run, twin)]
    assert reports[0]["pose_corrections"] == reports[1]["pose_corrections"]
    assert (run / "points/1.npy").read_bytes() == (twin / "points/1.npy").read_bytes()


def test_cli_exit_status_and_summary(good_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["reconstruct", str(good_run), "--quiet", "-j", "1"])
    assert exc.value.code == 1
    out = capsys.readouterr().out
    assert "target 1: skipped" in out and "target 2: NOT reconstructed: too few usable frames" in out
    main(["reconstruct", str(good_run), "--quiet", "--target", "1", "--force", "-j", "1",
          "--set", "reconstruction.refine_poses=false"])
    out = capsys.readouterr().out
    assert "target 1: ok" in out and "1 of 1 targets reconstructed" in out
    rep = json.loads((good_run / "reconstructions" / "1" / "reconstruction.json").read_text())
    assert rep["pose_corrections"] is None


def test_cli_not_a_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["reconstruct", str(tmp_path / "nothing")])
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert "nothing" in err and "Traceback" not in err


def test_without_motion_events_frames_are_chosen_by_visibility(tmp_path: Path) -> None:
    run = make_run(tmp_path, events=False, second_target=False, n_per_circle=6)
    (o,) = reconstruct_run(run, Config(), n_jobs=1, progress=False)
    assert o.status == "ok", o.reason
    rep = json.loads((run / "reconstructions" / "1" / "reconstruction.json").read_text())
    assert rep["selection"] == "visibility" and rep["frames_used"] == 12


def test_a_mapping_pass_the_uav_did_not_fly_falls_back_to_the_frames_that_see_the_target(tmp_path: Path) -> None:
    # blender_field's scripted survey: the replay decided a mapping pass for PBR 1 while the UAV
    # flew elsewhere (40 frames, all their depth beyond range): "too few usable frames: 0"; and
    # PBR 5's pass held 80 of the 138 frames that see it (its contact seen on one side).
    run = make_run(tmp_path, second_target=False, n_per_circle=6)
    ev = [{"t": 10.0, "kind": "motion", "from": "estimation", "to": "mapping", "target": 1, "reason": "converged"},
          {"t": 20.0, "kind": "motion", "from": "mapping", "to": "search", "target": 1, "reason": "done"}]
    (run / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in ev))
    (o,) = reconstruct_run(run, Config(), n_jobs=1, progress=False)
    assert o.status == "ok", o.reason
    rep = json.loads((run / "reconstructions" / "1" / "reconstruction.json").read_text())
    assert rep["selection"] == "visibility" and rep["frames_used"] == 12
    assert rep["frames"]["mapping_pass_used"] == 0 and rep["mapping_windows"] == [[10.0, 20.0]]
    # A pass holding 7 of the 12 frames that see the target gives way to them too; one holding all 12 stays.
    for end, selection, used in ((float(100 + 6 / RATE), "visibility", 12), (1e9, "mapping_pass", 12)):
        ev[0]["t"], ev[1]["t"] = 99.0, end
        (run / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in ev))
        (o,) = reconstruct_run(run, Config(), n_jobs=1, progress=False, force=True)
        rep = json.loads((run / "reconstructions" / "1" / "reconstruction.json").read_text())
        assert (rep["selection"], rep["frames_used"]) == (selection, used)


def test_the_fallback_reads_the_log_once_and_decodes_each_image_once(tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    # A pass holding 7 of the 12 frames that see the target gives way to the 12 (as above): the
    # 7 shared frames were decoded twice and the log read twice before.
    import pbrcli.io.logs
    import pbrcli.io.messages
    from pbrcli.pipeline.run_folder import load_run
    from pbrcli.reconstruction.run import build_jobs
    from pbrcli.reconstruction.target import camera_from_dict, load_frames

    run = make_run(tmp_path, second_target=False, n_per_circle=6)
    ev = [{"t": 99.0, "kind": "motion", "from": "estimation", "to": "mapping", "target": 1, "reason": "converged"},
          {"t": float(100 + 6 / RATE), "kind": "motion", "from": "mapping", "to": "search", "target": 1,
           "reason": "done"}]
    (run / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in ev))
    calls = {"open_log": 0, "to_image": 0}

    def counted(name: str, f: object) -> object:
        def wrapper(*a: object, **k: object) -> object:
            calls[name] += 1
            return f(*a, **k)  # type: ignore[operator]
        return wrapper

    monkeypatch.setattr(pbrcli.io.logs, "open_log", counted("open_log", pbrcli.io.logs.open_log))
    monkeypatch.setattr(pbrcli.io.messages, "to_image", counted("to_image", pbrcli.io.messages.to_image))
    cfg = Config()
    (job,) = build_jobs(load_run(run), cfg, "rgbd")
    frames = load_frames(job, cfg, camera_from_dict(job.camera), need_depth=True)
    assert (frames.selection, len(frames.colors), frames.counts["mapping_pass_used"]) == ("visibility", 12, 7)
    assert calls["open_log"] == 1 + (job.mount_source == "tf")  # the mount is read from /tf only with a gimbal
    assert calls["to_image"] == 24  # 12 colour + 12 depth, each once


def test_a_b_cylinder_wider_than_a_rock_is_not_reconstructed(tmp_path: Path) -> None:
    run = make_run(tmp_path, second_target=False, n_per_circle=3)
    targets = json.loads((run / "targets.json").read_text())
    targets["targets"][0]["b_cylinder"]["radius"] = 4.87
    (run / "targets.json").write_text(json.dumps(targets))
    (o,) = reconstruct_run(run, Config(), n_jobs=1, progress=False)
    assert o.status == "failed" and "max_mapping_radius" in o.reason and "4.87" in o.reason
    assert not (run / "reconstructions" / "1" / "dense.ply").exists()


@pytest.mark.parametrize("kind", ["no_depth_match", "unknown_encoding", "few_frames", "no_depth_topic"])
def test_bad_input_is_reported_not_raised(tmp_path: Path, kind: str) -> None:
    kw: dict[str, object] = {"second_target": False, "n_per_circle": 3}
    if kind == "no_depth_match":
        kw["depth_offset"] = 0.1  # every depth stamp 0.1 s from its colour frame
    elif kind == "unknown_encoding":
        kw["depth_encoding"] = "16UC1"
    elif kind == "no_depth_topic":
        kw["with_depth"] = False
    run = make_run(tmp_path, **kw)  # type: ignore[arg-type]
    if kind == "unknown_encoding":
        _rewrite_encoding(run, "16UC1", "64FC1")
    cfg = Config()
    if kind == "few_frames":
        from pbrcli.config import load_config

        cfg = load_config(None, ["reconstruction.min_frames=10"])
    (o,) = reconstruct_run(run, cfg, n_jobs=1, progress=False)
    assert o.status == "failed"
    expected = {"no_depth_match": "no depth frame within 0.02 s", "unknown_encoding": "could not be decoded",
                "few_frames": "too few usable frames: 6 < reconstruction.min_frames = 10",
                "no_depth_topic": "no depth image topic"}[kind]
    assert expected in (o.reason or ""), o.reason
    rep = json.loads((run / "reconstructions" / "1" / "reconstruction.json").read_text())
    assert rep["status"] == "failed" and expected in rep["reason"]
    assert not (run / "reconstructions" / "1" / "dense.ply").exists()


def _rewrite_encoding(run: Path, old: str, new: str) -> None:
    """Patch the depth encoding string in the bag in place (same length, so the bag stays valid)."""
    log = Path(json.loads((run / "run.json").read_text())["log"]["paths"][0])
    raw = log.read_bytes()
    assert len(old) == len(new)
    log.write_bytes(raw.replace(old.encode(), new.encode()))


def test_sfm_method_on_a_log_without_depth(tmp_path: Path) -> None:
    run = make_run(tmp_path, with_depth=False, second_target=False, n_per_circle=8, size=(320, 240))
    (o,) = reconstruct_run(run, Config(), method="sfm", n_jobs=1, progress=False)
    assert o.status == "ok", o.reason
    rep = json.loads((run / "reconstructions" / "1" / "reconstruction.json").read_text())
    assert rep["method"] == "sfm"
    # The synthetic log's poses drift by ~0.1 m: triangulation with them reprojects badly, so the
    # model comes from incremental mapping placed on the logged positions.
    from pbrcli.reconstruction.sfm import MAX_REPROJECTION_PX

    known = rep["sfm"]["known_poses_reprojection_error_px"]
    assert rep["sfm"]["route"] == ("incremental" if known > MAX_REPROJECTION_PX else "known_poses")
    assert rep["sfm"]["reprojection_error_px"] < MAX_REPROJECTION_PX
    assert rep["points"]["dense"] > 50
    assert read_laz(run / "reconstructions" / "1" / "compact.laz").points.shape[0] == rep["points"]["compact"]


def test_interrupted_run_leaves_nothing_trusted(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import pbrcli.reconstruction.target as target_mod
    from pbrcli.reconstruction.target import is_complete

    run = make_run(tmp_path, second_target=False, n_per_circle=4)

    def interrupted(path: object, cloud: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(target_mod, "write_laz", interrupted)
    in_process = Config(reconstruction=ReconstructionConfig(reproducible=False))  # the patch reaches no worker
    with pytest.raises(KeyboardInterrupt):
        reconstruct_run(run, in_process, n_jobs=1, progress=False)
    out = run / "reconstructions" / "1"
    assert not is_complete(out) and not (out / "reconstruction.json").exists()
    assert not list(run.rglob("*.tmp-pbrmap"))  # no half file under any name
    assert json.loads((run / "targets.json").read_text())["targets"][0]["state"] == "converged"
    monkeypatch.undo()
    (o,) = reconstruct_run(run, Config(), n_jobs=1, progress=False)
    assert o.status == "ok" and is_complete(out)


def test_cloud_recording_joins_the_replay_recording(tmp_path: Path) -> None:
    import subprocess
    import sys
    import uuid

    run = make_run(tmp_path, second_target=False, n_per_circle=3)
    info = json.loads((run / "run.json").read_text())
    info["log"]["sha256"], info["seed"] = "abc123", 7
    write_json(run / "run.json", info)
    (o,) = reconstruct_run(run, Config(), n_jobs=1, progress=False)
    assert o.status == "ok", o.reason
    rerun = Path(sys.executable).with_name("rerun")
    if not rerun.exists():
        pytest.skip("the rerun CLI is not installed beside this Python")
    out = subprocess.run([str(rerun), "rrd", "print", str(run / "reconstructions" / "1" / "cloud.rrd")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    # The id RerunRecorder gives the replay of this log and seed (pbrcli.pipeline.source).
    assert str(uuid.uuid5(uuid.NAMESPACE_URL, "pbrmap:abc123:7")) in out.stdout
    assert "/world/targets/1/reconstruction/dense" in out.stdout


@pytest.mark.parametrize(("fmt", "compressed"), [("ros2-sqlite3", False), ("mcap", True)])
def test_other_log_formats_and_compressed_images(tmp_path: Path, fmt: str, compressed: bool) -> None:
    run = make_run(tmp_path, second_target=False, n_per_circle=4, fmt=fmt, compressed=compressed)
    (o,) = reconstruct_run(run, Config(), n_jobs=1, progress=False)
    assert o.status == "ok", o.reason
    rep = json.loads((run / "reconstructions" / "1" / "reconstruction.json").read_text())
    assert rep["frames"]["paired"] == 8 and rep["frames_used"] == 8
    assert rep["points"]["dense"] > 3000


def test_run_without_camera_mount_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = make_run(tmp_path, second_target=False, n_per_circle=3)
    info = json.loads((run / "run.json").read_text())
    del info["T_b_c"]
    write_json(run / "run.json", info)
    with pytest.raises(SystemExit) as exc:
        main(["reconstruct", str(run), "-q"])
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert "run.json" in err and "T_b_c" in err and "Traceback" not in err


def test_a_killed_runs_half_files_are_removed_by_the_next(tmp_path: Path) -> None:
    """SIGKILL (or a power cut) mid-write leaves a temporary file no exit handler could remove: the next
    reconstruct of that target, and of the RUN, removes them (only pbrmap's own temporary names)."""
    run = make_run(tmp_path, second_target=False, n_per_circle=3)
    out = run / "reconstructions" / "1"
    out.mkdir(parents=True)
    half = [out / ".dense.ply.abc123.tmp-pbrmap", run / ".targets.json.x1.tmp-pbrmap",
            run / "points" / ".1.npy.y2.tmp-pbrmap"]
    for p in half:
        p.write_bytes(b"half")
    mine = out / "notes.txt"  # not pbrmap's: left alone
    mine.write_text("mine")
    (o,) = reconstruct_run(run, Config(), n_jobs=1, progress=False)
    assert o.status == "ok", o.reason
    assert not any(p.exists() for p in half) and mine.read_text() == "mine"
