"""Every log of ../shared/realworld-logs behaves as its MANIFEST.md says (one test per file)."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from pbrcli.errors import BadMessage, LogError
from pbrcli.io import messages as conv
from pbrcli.io.logs import LogWarning, open_log
from pbrcli.io.roles import find_roles


@pytest.fixture(scope="module")
def logs(shared_dir: Path) -> Path:
    return shared_dir / "realworld-logs"


def inspect(path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pbrcli", "inspect", str(path), *args],
                          capture_output=True, text=True, timeout=120)


def counts(path: Path) -> dict[str, int]:
    with open_log(path) as log:
        return {n: t.count for n, t in log.topics.items()}


def assert_one_line_error(path: Path) -> str:
    out = inspect(path)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0]
    return lines[0]


def test_evo_ros_example(logs: Path) -> None:
    path = logs / "evo/ROS_example.bag"
    with open_log(path) as log:
        assert sorted(t.count for t in log.topics.values()) == [5439, 8362, 12765]
        assert {t.msgtype for t in log.topics.values()} == {"geometry_msgs/msg/PoseStamped"}
        assert log.duration == pytest.approx(889, abs=1)
        roles = find_roles(log.topics)
        first = next(iter(log.messages([roles.pose or ""])))
        p = conv.to_pose(first.decode(), first.msgtype)
    assert roles.pose == "groundtruth" and roles.color is None and roles.detections is None
    assert np.all(np.isfinite(p.position))


def test_evo_tf_example_bag(logs: Path) -> None:
    path = logs / "evo/tf_example.bag"
    assert counts(path) == {"/tf": 517, "/tf_static": 1}
    with open_log(path) as log:
        trs = conv.to_transforms(next(iter(log.messages(["/tf_static"]))).decode())
        assert find_roles(log.topics).tf_static == "/tf_static"
    assert trs and all(t.parent and t.child for t in trs)


def test_evo_tf_example_ros2_sqlite3(logs: Path) -> None:
    path = logs / "evo/tf_example"
    with open_log(path) as log:
        assert log.storage == "ros2-sqlite3"
        assert {n: t.count for n, t in log.topics.items()} == {"/tf": 517, "/tf_static": 1}
        assert sum(len(conv.to_transforms(m.decode())) for m in log.messages(["/tf"])) >= 517


def test_evo_nav2_turtlebot_mcap(logs: Path) -> None:
    path = logs / "evo/nav2_turtlebot.mcap"
    with open_log(path) as log:
        c = {n: t.count for n, t in log.topics.items()}
        assert c["/odom"] == 2639 and c["/tf"] == 5422 and "/tf_static" in c and "/amcl_pose" in c
        assert log.topics["/odom"].msgtype == "nav_msgs/msg/Odometry"
        roles = find_roles(log.topics)
        poses = [conv.to_pose(m.decode(), m.msgtype) for m in log.messages(["/odom"])]
    assert roles.pose == "/odom" and len(poses) == 2639
    assert [p.t for p in poses] == sorted(p.t for p in poses)


def test_fiducials_aruco_images(logs: Path) -> None:
    path = logs / "fiducials/aruco_images.bag"
    assert counts(path) == {"/raspicam_node/camera_info": 15, "/raspicam_node/image/compressed": 1}
    with open_log(path) as log:
        roles = find_roles(log.topics)
        cam = conv.to_camera_model(next(iter(log.messages([roles.camera_info or ""]))).decode())
        msg = next(iter(log.messages(["/raspicam_node/image/compressed"])))
        img = conv.to_image(msg.decode(), msg.msgtype)
    # MANIFEST.md says 1280x720; the JPEG's own SOF0 header and the CameraInfo both say 1280x960.
    assert (img.width, img.height) == (cam.width, cam.height) == (1280, 960)
    assert img.pixels.dtype == np.uint8 and img.pixels.std() > 10


def test_fiducials_db3_without_metadata_names_the_unknown_type(logs: Path) -> None:
    path = logs / "fiducials/ros2_noMetadata/aruco_transforms.db3"
    with open_log(path) as log:
        t = log.topics["/fiducial_transforms"]
        assert t.count == 1 and not t.definition_available
        msg = next(iter(log.messages()))
        with pytest.raises(LogError, match="fiducial_msgs/msg/FiducialTransformArray"):
            msg.decode()
    out = inspect(path)
    assert out.returncode == 0 and "no definition" in out.stdout and "FiducialTransformArray" in out.stdout


def test_robot_localization_gps(logs: Path) -> None:
    path = logs / "robot_localization/test1.bag"
    with open_log(path) as log:
        c = {n: t.count for n, t in log.topics.items()}
        assert c == {"/imu/data": 11865, "/husky_velocity_controller/odom": 3952, "/fix": 989}
        assert log.duration == pytest.approx(395, abs=1)
        roles = find_roles(log.topics)
        fix = conv.to_gps(next(iter(log.messages(["/fix"]))).decode())
    assert roles.gps == "/fix" and roles.pose == "/husky_velocity_controller/odom"
    assert -90 <= fix.latitude <= 90 and fix.latitude != 0


@pytest.mark.parametrize("name", ["example-bz2.bag", "example-lz4.bag"])
def test_rosbagjs_compressed_chunks(logs: Path, name: str) -> None:
    with open_log(logs / "rosbag.js" / name) as log:
        assert log.message_count == 8647
        n = sum(1 for m in log.messages() if m.decode() is not None)
    assert n == 8647


def test_rosbagjs_unsorted_chunks_come_out_in_time_order(logs: Path) -> None:
    with open_log(logs / "rosbag.js/example-unsorted-chunks.bag") as log:
        msgs = list(log.messages())
        assert list(log.topics) == ["foo"]
    times = [m.log_time for m in msgs]
    assert len(times) == 3 and times == sorted(times)


def test_rosbagjs_no_messages(logs: Path) -> None:
    path = logs / "rosbag.js/no-messages.bag"
    with open_log(path) as log:
        assert log.message_count == 0 and list(log.messages()) == []
    assert "no messages" in assert_one_line_error(path)


def test_webviz_invalid_bag(logs: Path) -> None:
    path = logs / "webviz/invalid.bag"
    with pytest.raises(LogError):
        open_log(path)
    assert_one_line_error(path)


def test_webviz_empty_message_definition(logs: Path) -> None:
    path = logs / "webviz/bag-with-empty-message-definition.bag"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with open_log(path) as log:
            t = next(iter(log.topics.values()))
            assert t.count == 14 and not t.definition_available
            assert len(list(log.messages())) == 14  # the raw messages still stream
    assert any(issubclass(w.category, LogWarning) and "empty message definition" in str(w.message) for w in caught)
    out = inspect(path)
    assert out.returncode == 0 and "empty message definition" in out.stderr


def test_keelson_corrupted_mcap(logs: Path) -> None:
    path = logs / "keelson/2024-05-15.mcap"
    with pytest.raises(LogError):
        open_log(path)
    assert_one_line_error(path)


def test_cartpole_plain_json_mcap(logs: Path) -> None:
    path = logs / "cart-pole/out_of_bounds.mcap"
    with open_log(path) as log:
        assert log.storage == "mcap" and log.topics["/cartpole/state"].count == 244
        first = next(iter(log.messages(["/cartpole/state"]))).decode()
    assert isinstance(first, dict)
    out = inspect(path, "--json")
    assert out.returncode == 0
    rep = json.loads(out.stdout)
    assert rep["roles"]["pose"] is None and "no poses: replay cannot run" in rep["capabilities"][0]


def test_ros_numpy_both_images_decode(logs: Path) -> None:
    with open_log(logs / "ros_numpy/test.bag") as log:
        raw = next(iter(log.messages(["/image"])))
        png = next(iter(log.messages(["/compressedimage"])))
        a = conv.to_image(raw.decode(), raw.msgtype)
        b = conv.to_image(png.decode(), png.msgtype)
    assert a.source_encoding == "rgb8" and a.pixels.ndim == 3 and a.pixels.shape[2] == 3
    assert b.pixels.ndim == 3 and b.width > 0 and b.height > 0


def test_rosbag2_sqlite3_talker_is_not_silently_empty(logs: Path) -> None:
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        with open_log(logs / "rosbag2/sqlite3_talker") as log:
            msgs = list(log.messages())
            texts = [m.decode().data for m in msgs if m.topic == "/topic"]
            rosout = [m.decode().msg for m in msgs if m.topic == "/rosout"]
    assert len(msgs) == 20 and texts[0] == "Hello, world! 0" and len(texts) == 10
    assert rosout[0] == "Publishing: 'Hello, world! 0'"  # its stub stored definition is replaced


def test_rosbag2_split_mcap_in_time_order(logs: Path) -> None:
    path = logs / "rosbag2/mcap_wbag"
    with open_log(path) as log:
        assert log.storage == "ros2-mcap" and log.message_count == 6074
        assert all(not n.startswith("/") for n in log.topics)
        msgs = list(log.messages())
    times = [m.log_time for m in msgs]
    assert len(msgs) == 6074 and times == sorted(times)
    assert all(isinstance(m.decode().data, str) for m in msgs[::500])


def test_rosbag2_cdr_test_types_with_stored_definitions(logs: Path) -> None:
    with open_log(logs / "rosbag2/mcap_cdr_test") as log:
        assert {n: t.count for n, t in log.topics.items()} == {"/array_topic": 4, "/test_topic": 3}
        decoded = [m.decode() for m in log.messages()]
    assert len(decoded) == 7 and all(d is not None for d in decoded)


def test_rosbag2_wrong_serialization_format(logs: Path) -> None:
    path = logs / "rosbag2/mcap_wrong_rmw_test"
    with pytest.raises(LogError, match="wrong_format"):
        open_log(path)
    assert "wrong_format" in assert_one_line_error(path)


def test_rviz_satellite_gps(logs: Path) -> None:
    with open_log(logs / "rviz_satellite/sample.bag") as log:
        assert {n: t.count for n, t in log.topics.items()} == {"/gps/fix": 151}
        fixes = []
        for m in log.messages():
            try:
                fixes.append(conv.to_gps(m.decode()))
            except BadMessage:
                pass
        assert find_roles(log.topics).gps == "/gps/fix"
    assert len(fixes) >= 140 and all(abs(f.latitude) <= 90 for f in fixes)


def test_upteko_mavros_altitude(logs: Path) -> None:
    with open_log(logs / "upteko_aruco/altitude.bag") as log:
        t = log.topics["/mavros/altitude"]
        assert t.count == 2598 and t.msgtype == "mavros_msgs/msg/Altitude"
        alts = [m.decode().relative for m in log.messages()]
    assert len(alts) == 2598 and np.all(np.isfinite(alts))


def test_aux_tools_custom_detection_type_is_not_taken(logs: Path) -> None:
    path = logs / "aux_tools/detections.bag"
    with open_log(path) as log:
        assert log.topics["/detection/target"].count == 3142
        roles = find_roles(log.topics)
        assert sum(1 for m in log.messages() if m.decode() is not None) == 3142
    assert roles.detections is None
    rep = json.loads(inspect(path, "--json").stdout)
    assert rep["roles"]["detections"] is None
