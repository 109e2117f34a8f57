"""Topic roles: the rules pick the right topic, say why, and overrides are checked."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_io_fixtures import (
    COLOR,
    COLOR_INFO,
    DEPTH,
    DETS,
    GPS,
    POSE,
    SETPOINT,
    TF_STATIC,
    write_flight,
)

from pbrcli.errors import UsageError
from pbrcli.io.logs import TopicInfo, open_log
from pbrcli.io.roles import capabilities, find_roles


def topics(*items: tuple[str, str, int] | tuple[str, str, int, bool]) -> dict[str, TopicInfo]:
    out = {}
    for it in items:
        name, typ, count = it[0], it[1], it[2]
        ok = it[3] if len(it) > 3 else True
        out[name] = TopicInfo(name, typ, count, float(count), bool(ok))
    return out


def test_roles_of_a_written_flight(tmp_path: Path) -> None:
    with open_log(write_flight(tmp_path / "f", "ros1", n=2)) as log:
        roles = find_roles(log.topics)
    assert (roles.pose, roles.color, roles.depth, roles.camera_info, roles.detections, roles.gps, roles.tf_static) == (
        POSE, COLOR, DEPTH, COLOR_INFO, DETS, GPS, TF_STATIC)
    assert SETPOINT in roles.reasons["pose"] and "MAVROS local position" in roles.reasons["pose"]
    assert "/camera/depth/camera_info" in roles.reasons["camera_info"]
    assert capabilities(roles)[0] == "replay can run from the logged detections"


def test_pose_preferences() -> None:
    t = topics(("/odom", "nav_msgs/msg/Odometry", 5000), ("/mavros/local_position/pose", "geometry_msgs/msg/PoseStamped", 100),
               ("/mavros/setpoint_position/local", "geometry_msgs/msg/PoseStamped", 9000))
    assert find_roles(t).pose == "/mavros/local_position/pose"
    del t["/mavros/local_position/pose"]
    roles = find_roles(t)
    assert roles.pose == "/odom" and "set-point" in roles.reasons["pose"]
    t2 = topics(("/a", "geometry_msgs/msg/PoseStamped", 10), ("/b", "geometry_msgs/msg/PoseStamped", 30),
                ("/c", "geometry_msgs/msg/PoseWithCovarianceStamped", 99))
    assert find_roles(t2).pose == "/b"  # same rank: more messages wins
    t3 = topics(("/mavros/local_position/odom", "nav_msgs/msg/Odometry", 10), ("/vrpn/pose", "geometry_msgs/msg/PoseStamped", 99))
    assert find_roles(t3).pose == "/mavros/local_position/odom"


def test_images_depth_and_camera_info() -> None:
    t = topics(("/cam/rgb/image_raw/compressed", "sensor_msgs/msg/CompressedImage", 30),
               ("/cam/rgb/image_raw", "sensor_msgs/msg/Image", 30),
               ("/cam/infra1/image_rect_raw", "sensor_msgs/msg/Image", 30),
               ("/cam/depth/image_rect_raw", "sensor_msgs/msg/Image", 30),
               ("/cam/aligned_depth_to_color/image_raw", "sensor_msgs/msg/Image", 30),
               ("/cam/depth/camera_info", "sensor_msgs/msg/CameraInfo", 30),
               ("/cam/rgb/camera_info", "sensor_msgs/msg/CameraInfo", 30))
    roles = find_roles(t)
    assert roles.color == "/cam/rgb/image_raw"
    assert roles.depth == "/cam/aligned_depth_to_color/image_raw"
    assert roles.camera_info == "/cam/rgb/camera_info"
    only_depth_info = topics(("/cam/rgb/image_raw", "sensor_msgs/msg/Image", 3), ("/cam/depth/camera_info", "sensor_msgs/msg/CameraInfo", 3))
    assert find_roles(only_depth_info).camera_info == "/cam/depth/camera_info"  # better than none
    assert find_roles(topics(("/cam/depth/image", "sensor_msgs/msg/Image", 3))).color is None
    # image_transport's last level does not hide the camera namespace
    compressed = topics(("/r200/rgb/image_raw/compressed", "sensor_msgs/msg/CompressedImage", 3),
                        ("/r200/camera_info", "sensor_msgs/msg/CameraInfo", 3),
                        ("/r200/rgb/camera_info", "sensor_msgs/msg/CameraInfo", 3))
    roles = find_roles(compressed)
    assert roles.camera_info == "/r200/rgb/camera_info" and "beside the colour topic" in roles.reasons["camera_info"]


def test_unknown_or_undecodable_detection_types_are_not_taken() -> None:
    t = topics(("/detection/target", "drogone_msgs/msg/TargetDetection", 3142),
               ("/yolo", "darknet_ros_msgs/msg/BoundingBoxes", 10, False))
    roles = find_roles(t)
    assert roles.detections is None and "/yolo cannot be decoded" in roles.reasons["detections"]
    t2 = topics(("/det", "vision_msgs/msg/Detection2DArray", 3), ("/bb", "darknet_ros_msgs/msg/BoundingBoxes", 9))
    assert find_roles(t2).detections == "/bb"


def test_gps_and_tf_static() -> None:
    t = topics(("/mavros/global_position/raw/fix", "sensor_msgs/msg/NavSatFix", 50),
               ("/mavros/global_position/global", "sensor_msgs/msg/NavSatFix", 10),
               ("/tf", "tf2_msgs/msg/TFMessage", 500), ("/tf_static", "tf2_msgs/msg/TFMessage", 1))
    roles = find_roles(t)
    assert roles.gps == "/mavros/global_position/global" and roles.tf_static == "/tf_static"
    assert find_roles(topics(("/tf", "tf2_msgs/msg/TFMessage", 500))).tf_static is None


def test_overrides() -> None:
    t = topics(("/a", "geometry_msgs/msg/PoseStamped", 10), ("/b", "geometry_msgs/msg/PoseStamped", 30),
               ("/img", "sensor_msgs/msg/Image", 3))
    roles = find_roles(t, {"pose": "/a"})
    assert roles.pose == "/a" and "--topic" in roles.reasons["pose"]
    with pytest.raises(UsageError, match="no topic /zzz"):
        find_roles(t, {"pose": "/zzz"})
    with pytest.raises(UsageError, match="unknown role"):
        find_roles(t, {"posture": "/a"})
    with pytest.raises(UsageError, match="cannot be the pose"):
        find_roles(t, {"pose": "/img"})


def test_capabilities_sentences() -> None:
    none = find_roles({})
    caps = capabilities(none)
    assert "no poses: replay cannot run" in caps[0]
    assert not any(c.startswith("replay can run") for c in caps)
    t = topics(("/mavros/local_position/pose", "geometry_msgs/msg/PoseStamped", 10), ("/cam/image", "sensor_msgs/msg/Image", 3))
    caps = capabilities(find_roles(t))
    assert caps[0] == "replay can run with a detector"
    assert "no detection topic: replay needs --detector MODEL.onnx" in caps
    assert "no depth: reconstruct will use --method sfm" in caps


def test_the_rangefinder_is_a_downward_range_topic() -> None:
    t = topics(("/mavros/distance_sensor/rangefinder_pub", "sensor_msgs/msg/Range", 100),
               ("/sonar/front", "sensor_msgs/msg/Range", 500),
               ("/obstacle/up_range", "sensor_msgs/Range", 500),
               ("/misc/range", "sensor_msgs/msg/Range", 900))
    roles = find_roles(t)
    assert roles.rangefinder == "/mavros/distance_sensor/rangefinder_pub"
    assert "downward rangefinder" in roles.reasons["rangefinder"]
    # a range sensor of no stated direction is taken when nothing better is there; sideways or upward never
    assert find_roles({k: v for k, v in t.items() if k != "/mavros/distance_sensor/rangefinder_pub"}
                      ).rangefinder == "/misc/range"
    assert find_roles({k: t[k] for k in ("/sonar/front", "/obstacle/up_range")}).rangefinder is None
