"""Logs the reading-layer tests write: a small survey flight in every format (helpers + their own checks)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pbrcli.data import Detections, GpsFix, Image, PoseStamped, Transform
from pbrcli.geometry.camera import CameraModel
from pbrcli.io.writer import LogWriter

SUFFIX = {"ros1": ".bag", "ros2-sqlite3": "", "ros2-mcap": "", "mcap": ".mcap"}
FORMATS = ("ros1", "ros2-sqlite3", "ros2-mcap", "mcap")

POSE = "/mavros/local_position/pose"
SETPOINT = "/mavros/setpoint_position/local"
COLOR = "/camera/color/image_raw"
COLOR_INFO = "/camera/color/camera_info"
DEPTH = "/camera/aligned_depth_to_color/image_raw"
DEPTH_INFO = "/camera/depth/camera_info"
DETS = "/darknet_ros/bounding_boxes"
GPS = "/mavros/global_position/global"
TF_STATIC = "/tf_static"

W, H = 64, 48
T0 = 1_700_000_000.0
CAMERA = CameraModel(K=np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]]), width=W, height=H,
                     distortion=np.array([0.01, -0.002, 0.0, 0.0, 0.0]), frame_id="camera_color_optical_frame")


def colour_frame(i: int) -> np.ndarray:
    """A deterministic RGB test pattern (distinct channels, so channel swaps show)."""
    yy, xx = np.mgrid[0:H, 0:W]
    return np.stack([(xx * 4 + i) % 256, (yy * 5) % 256, np.full_like(xx, 200 - i)], axis=2).astype(np.uint8)


def depth_frame(i: int) -> np.ndarray:
    """Depth in metres, whole millimetres so 16UC1 round-trips exactly; a hole of zeros."""
    yy, xx = np.mgrid[0:H, 0:W]
    d = (2000 + xx * 10 + yy + i).astype(np.float32) / 1000.0
    d[:4, :4] = 0.0
    return d


def write_flight(path: Path, fmt: str, n: int = 5, *, family: str = "darknet", vision_layout: str | None = None,
                 compressed: bool = False, color_encoding: str | None = None, depth_encoding: str | None = None,
                 det_topic: str = DETS, compression: str | None = None) -> Path:
    """A short flight: pose at 2n, colour/depth/info/detections at n frames, GPS, /tf_static, a set-point."""
    sfx = SUFFIX[fmt]
    out = Path(str(path) + sfx) if sfx and not str(path).endswith(sfx) else Path(path)
    with LogWriter(out, fmt, vision_layout=vision_layout, compression=compression) as w:
        w.write_tf_static(TF_STATIC, [
            Transform(T0, "base_link", "camera_link", np.array([0.1, 0.0, -0.01]), np.array([0, 0.5, 0, 0.8660254])),
            Transform(T0, "camera_link", "camera_color_optical_frame", np.zeros(3), np.array([-0.5, 0.5, -0.5, 0.5])),
        ])
        for k in range(2 * n):
            t = T0 + 0.05 * k
            w.write_pose(POSE, PoseStamped(t, np.array([0.1 * k, 2.0, 10.0]), np.array([0, 0, 0, 1.0]), "map"))
            w.write_pose(SETPOINT, PoseStamped(t, np.array([5.0, 5.0, 10.0]), np.array([0, 0, 0, 1.0]), "map"))
        for i in range(n):
            t = T0 + 0.1 * i + 0.001
            w.write_camera_info(COLOR_INFO, t, CAMERA)
            w.write_camera_info(DEPTH_INFO, t, CAMERA)
            w.write_image(COLOR, Image(t, colour_frame(i), frame_id=CAMERA.frame_id), compressed=compressed,
                          encoding=color_encoding)
            w.write_image(DEPTH, Image(t, depth_frame(i), is_depth=True, frame_id=CAMERA.frame_id),
                          compressed=compressed, encoding=depth_encoding)
            boxes = np.array([[10.0 + i, 12.0, 30.0 + i, 40.0], [1.0, 2.0, 5.0, 9.0]])[: 1 + i % 2]
            w.write_detections(det_topic, Detections(t, boxes, np.array([0.9, 0.4])[: len(boxes)],
                                                     ("pbr", "7")[: len(boxes)], CAMERA.frame_id), family=family)
            w.write_gps(GPS, GpsFix(t, 34.6 + 1e-6 * i, -112.4, 1600.0 + i, 0))
    return out


def flight_counts(n: int = 5) -> dict[str, int]:
    """The message count of each topic :func:`write_flight` writes."""
    return {POSE: 2 * n, SETPOINT: 2 * n, COLOR: n, COLOR_INFO: n, DEPTH: n, DEPTH_INFO: n, DETS: n, GPS: n,
            TF_STATIC: 1}


def test_write_flight_names_outputs_by_format(tmp_path: Path) -> None:
    paths = {fmt: write_flight(tmp_path / f"f_{fmt.replace('-', '_')}", fmt, n=2) for fmt in FORMATS}
    assert paths["ros1"].suffix == ".bag" and paths["ros1"].is_file()
    assert paths["mcap"].suffix == ".mcap" and paths["mcap"].is_file()
    assert (paths["ros2-sqlite3"] / "metadata.yaml").is_file() and list(paths["ros2-sqlite3"].glob("*.db3"))
    assert (paths["ros2-mcap"] / "metadata.yaml").is_file() and list(paths["ros2-mcap"].glob("*.mcap"))
    # nothing temporary is left beside the outputs
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in paths.values())
