"""End to end: a simulated survey writes a real log that pbrmap reads, deterministic, with its truth."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pbrcli.cli import main
from pbrcli.config import Config
from pbrcli.geometry.se3 import make_transform
from pbrcli.io import messages as conv
from pbrcli.io.logs import open_log
from pbrcli.io.roles import ROLES as ALL_ROLES
from pbrcli.io.roles import find_roles
from pbrcli.io.tf import read_mount
from pbrcli.sim.detector import score_detections, visible_boxes
from pbrcli.sim.render import RgbdRenderer
from pbrcli.sim.scenario import parse_scenario
from pbrcli.sim.survey import sim_camera, simulate
from pbrcli.sim.truth import log_sha256
from pbrcli.sim.world import build_world

TINY = """
name = "tiny"
seed = 3
[area]
min = [-5.0, -4.0]
max = [5.0, 4.0]
margin = 5.0
resolution = 0.3
[camera]
width = 160
height = 120
rate_hz = 2.0
estimation_rate_hz = 0.5
search_rate_hz = 0.25
[flight]
altitude = 6.0
[[pbr]]
position = [1.0, 0.5]
size = 1.0
pedestal_height = 0.5
[[distractor]]
position = [-3.0, 2.0]
size = 1.2
"""

# every role but the rangefinder: the scripted flights log none (their plans get the true terrain;
# the closed loop logs one, tests/test_closed_loop.py)
ROLES = tuple(r for r in ALL_ROLES if r != "rangefinder")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("sim")
    (root / "tiny.toml").write_text(TINY)
    sc = parse_scenario(TINY, root / "tiny.toml")
    out = {}
    for run in ("a", "b"):
        (root / run).mkdir()
        out[run] = simulate(sc, Config(), root / run / "tiny.bag")
    return {"root": root, "scenario": sc, **out}


def test_same_scenario_and_seed_give_the_same_bytes(tiny: dict[str, Any]) -> None:
    a, b = tiny["a"], tiny["b"]
    assert a.log.read_bytes() == b.log.read_bytes()
    assert a.truth.read_bytes() == b.truth.read_bytes()
    stem = tiny["root"] / "a" / "tiny.truth"
    for name in ("poses.npy", "meshes/pbr_1.ply", "meshes/pbr_1_rock.ply"):
        assert (Path(f"{stem}.{name}")).read_bytes() == Path(str(stem).replace("/a/", "/b/") + f".{name}").read_bytes()


def test_log_has_every_role_and_the_authors_topics(tiny: dict[str, Any]) -> None:
    with open_log(tiny["a"].log) as log:
        roles = find_roles(log.topics)
        assert all(getattr(roles, r) for r in ROLES), roles
        assert roles.pose == "/mavros/local_position/pose"
        assert roles.color == "/r200/rgb/image_raw/compressed"
        assert roles.depth == "/r200/depth/image_raw/compressedDepth"
        assert roles.detections == "/darknet_ros/bounding_boxes"
        assert log.topics[roles.pose].rate_hz == pytest.approx(30.0, rel=0.01)
        assert log.topics[roles.detections].rate_hz == pytest.approx(10.0, rel=0.01)
        first = next(iter(log.messages([roles.pose])))
        p = conv.to_pose(first.decode(), first.msgtype)
        assert np.linalg.norm(p.position) < 0.2  # the local frame starts at the take-off point


def test_truth_file_describes_the_log(tiny: dict[str, Any]) -> None:
    res = tiny["a"]
    truth = json.loads(res.truth.read_text())
    assert truth["log"]["sha256"] == log_sha256(res.log)
    assert truth["log"]["format"] == "ros1"
    assert len(truth["pbrs"]) == 1 and len(truth["distractors"]) == 1
    p = truth["pbrs"][0]
    for key in ("centre", "b_cylinder", "volume", "centre_of_mass", "contact_points", "alpha_deg", "alpha_rad",
                "alpha_direction_deg"):
        assert key in p
    assert p["alpha_rad"] == pytest.approx(np.radians(p["alpha_deg"]), abs=1e-6)
    poses = np.load(res.truth.parent / truth["trajectory_file"])
    assert poses.shape[1] == 8 and poses.shape[0] == res.counts["poses"]
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(res.truth.parent / p["rock_mesh_file"])
    assert mesh.is_watertight()
    kinds = [s["kind"] for s in truth["flight"]]
    assert kinds[0] == "takeoff" and kinds[-1] == "land"
    assert {"search", "estimation", "mapping"} <= set(kinds)


def _log_mount(log: Any) -> Any:
    """The camera mount track of a simulated log, read from its /tf_static and /tf (the gimbal)."""
    roles = find_roles(log.topics)
    info = next(iter(log.messages([roles.camera_info])))
    found = read_mount(log, roles.tf_static, roles.tf, conv.to_camera_model(info.decode()).frame_id, ["base_link"])
    assert found.track is not None and found.source == "tf"
    return found.track


def test_logged_poses_carry_the_estimate_error(tiny: dict[str, Any]) -> None:
    res = tiny["a"]
    truth = json.loads(res.truth.read_text())
    true = np.load(res.truth.parent / truth["trajectory_file"])
    with open_log(res.log) as log:
        est = np.array([conv.to_pose(m.decode(), m.msgtype).position for m in log.messages(["/mavros/local_position/pose"])])
    err = np.linalg.norm(est[:, :2] - true[:, 1:3], axis=1)
    # A smooth random walk of 0.3 m std over a few minutes: not zero, not wild, and smooth.
    assert 0.02 < err.mean() < 1.0
    assert np.abs(np.diff(est[:, 0] - true[:, 1])).max() < 0.2


def test_detector_precision_and_recall_measured_from_the_log(tiny: dict[str, Any]) -> None:
    """Re-score the logged boxes against truth boxes rendered again from the true trajectory."""
    res, sc = tiny["a"], tiny["scenario"]
    truth = json.loads(res.truth.read_text())
    true = np.load(res.truth.parent / truth["trajectory_file"])
    cfg = Config()
    world = build_world(sc)
    cam = sim_camera(sc, cfg)
    renderer = RgbdRenderer(world.objects, cam)
    frames = []
    with open_log(res.log) as log:
        mount = _log_mount(log)
        for m in log.messages(["/darknet_ros/bounding_boxes"]):
            det = conv.to_detections(m.decode(), m.msgtype)
            i = int(np.argmin(np.abs(true[:, 0] - det.t)))
            assert abs(true[i, 0] - det.t) < 1e-6
            T_w_c = make_transform(true[i, 1:4], true[i, 4:8]) @ mount.at([det.t])[0]
            pbrs, _ = visible_boxes(renderer.labels(T_w_c), 1, sc.get("detector", "min_pixels"))
            frames.append((det.boxes, np.array([pbrs[k] for k in sorted(pbrs)]).reshape(-1, 4)))
    precision, recall, _, _, n_true = score_detections(frames)
    assert n_true > 500
    assert abs(precision - 0.887) < 0.03
    assert abs(recall - 0.783) < 0.03


def test_ros2_mcap_with_other_targets(tmp_path: Path) -> None:
    text = TINY.replace("[flight]\n", "[flight]\nsearch = false\n")
    sc = parse_scenario(text, tmp_path / "s.toml")
    res = simulate(sc, Config(), tmp_path / "bag", fmt="ros2-mcap", precision=0.95, recall=0.6, seed=9)
    assert (tmp_path / "bag").is_dir() and (tmp_path / "bag.truth.json").is_file()
    with open_log(res.log) as log:
        roles = find_roles(log.topics)
        assert all(getattr(roles, r) for r in ROLES), roles
        assert roles.color == "/camera/color/image_raw/compressed"
        assert log.topics[roles.detections].msgtype.startswith("vision_msgs/")
        boxes = sum(len(conv.to_detections(m.decode(), m.msgtype)) for m in log.messages([roles.detections]))
    from mcap.reader import make_reader  # any MCAP tool reads it, not only rosbags

    with open(next((tmp_path / "bag").glob("*.mcap")), "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    assert {c.topic for c in summary.channels.values()} >= {"/camera/color/image_raw/compressed",
                                                           "/camera/aligned_depth_to_color/image_raw/compressedDepth",
                                                           "/camera/color/camera_info", "/detections"}
    truth = json.loads(res.truth.read_text())
    assert truth["seed"] == 9 and boxes == truth["detector"]["detections"]
    assert abs(truth["detector"]["precision"] - 0.95) < 0.03
    assert abs(truth["detector"]["recall"] - 0.6) < 0.03


def test_cli_refuses_a_bad_scenario_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(TINY + "\n[[pbr]]\nposition = [1.2, 0.4]\n")
    with pytest.raises(SystemExit) as exit_:
        main(["simulate", str(bad), "-o", str(tmp_path / "x.bag"), "-q"])
    assert exit_.value.code == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "overlaps pbr 1" in err and "bad.toml" in err
    assert not (tmp_path / "x.bag").exists()


def test_logged_depth_lands_on_the_true_surfaces(tiny: dict[str, Any]) -> None:
    """Back-project logged depth with the true pose, K and the logged gimbal mount: points lie on the world."""
    import open3d as o3d

    res, sc = tiny["a"], tiny["scenario"]
    truth = json.loads(res.truth.read_text())
    true = np.load(res.truth.parent / truth["trajectory_file"])
    world = build_world(sc)
    scene = o3d.t.geometry.RaycastingScene()
    for obj in world.objects:
        scene.add_triangles(o3d.core.Tensor(obj.mesh.vertices.astype(np.float32)),  # type: ignore[call-overload]
                            o3d.core.Tensor(obj.mesh.triangles.astype(np.uint32)))  # type: ignore[call-overload]
    with open_log(res.log) as log:
        mount = _log_mount(log)
        # the gimbal moved during the flight (the base circle and the mapping circles)
        depression = np.degrees(mount.depression(mount.stamps))
        assert depression.max() == pytest.approx(60.0) and depression.min() == pytest.approx(15.0)
        info = next(iter(log.messages(["/r200/rgb/camera_info"])))
        K = conv.to_camera_model(info.decode()).K
        dists = []
        for k, m in enumerate(log.messages(["/r200/depth/image_raw/compressedDepth"])):
            if k % 10:
                continue
            im = conv.to_image(m.decode(), m.msgtype)
            d = np.asarray(im.pixels, dtype=float)
            v, u = np.nonzero(d > 0)
            z = d[v, u]
            pc = np.column_stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z])
            i = int(np.argmin(np.abs(true[:, 0] - im.t)))
            T_w_c = make_transform(true[i, 1:4], true[i, 4:8]) @ mount.at([im.t])[0]
            pw = pc @ T_w_c[:3, :3].T + T_w_c[:3, 3]
            dists.append(scene.compute_distance(o3d.core.Tensor(pw.astype(np.float32))).numpy())  # type: ignore[call-overload]
    dist = np.concatenate(dists)
    assert len(dist) > 10000
    # Depth noise 0.001 z^2 and disparity steps at up to 10 m: a few cm; a wrong frame would be metres.
    assert np.median(dist) < 0.03 and np.percentile(dist, 95) < 0.15


def test_cli_simulate_writes_log_and_truth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = TINY.replace("[flight]\n", "[flight]\nsearch = false\nestimation = false\n")
    (tmp_path / "s.toml").write_text(text)
    main(["simulate", str(tmp_path / "s.toml"), "-o", str(tmp_path / "out" / "f.bag"), "--truth",
          str(tmp_path / "t.json"), "--format", "ros2-sqlite3", "--precision", "0.9", "--recall", "0.8", "-q"])
    out = capsys.readouterr().out
    assert "detector: precision" in out and str(tmp_path / "t.json") in out
    truth = json.loads((tmp_path / "t.json").read_text())
    assert truth["log"]["format"] == "ros2-sqlite3" and truth["detector"]["precision_target"] == 0.9
    assert [s["kind"] for s in truth["flight"]] == ["takeoff", "mapping", "transit", "transit", "land"]
    with open_log(tmp_path / "out" / "f.bag") as log:
        assert log.storage.startswith("ros2") and all(getattr(find_roles(log.topics), r) for r in ROLES)


def test_interrupted_survey_leaves_no_log(tmp_path: Path) -> None:
    sc = parse_scenario(TINY, tmp_path / "s.toml")

    def stop(done: int, total: int) -> None:
        if done > 300:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        simulate(sc, Config(), tmp_path / "f.bag", progress=stop)
    assert list(tmp_path.iterdir()) == []  # neither the log, nor its temporary, nor a truth file
