"""A synthetic flight for replay tests: a UAV circling one box-shaped rock.

The camera (the authors' mount, 60 deg below the horizon) flies a horizontal
circle around the rock, yawed towards it; each detection is the bounding box
of the projected corners of the rock's 3D box. Detections are logged late
(log time = image stamp + latency), as real detectors are.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pbrcli.config import Config
from pbrcli.data import Detections, PoseStamped
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import invert, make_transform, matrix_to_quat

ROCK_CENTRE = np.array([3.0, -2.0, 0.6])
ROCK_HALF = np.array([0.5, 0.4, 0.6])


@dataclass(frozen=True)
class Flight:
    duration: float = 60.0
    pose_hz: float = 30.0
    det_hz: float = 10.0
    latency: float = 0.12
    altitude: float = 8.0
    speed: float = 1.0
    take_off: float = 0.0  # seconds of climb from z = 0 before circling (0: start at altitude)


def camera() -> CameraModel:
    return CameraModel.from_fov(640, 480, 60.0)


def T_b_c(cfg: Config | None = None) -> np.ndarray:
    c = (cfg or Config()).camera
    return make_transform(c.extrinsic_translation, c.extrinsic_quaternion)


def body_pose(t: float, f: Flight) -> tuple[np.ndarray, np.ndarray]:
    """Position and quaternion (x, y, z, w) of the body at time t (s)."""
    dz = f.altitude - ROCK_CENTRE[2]
    radius = dz / math.tan(math.radians(60.0))
    if f.take_off > 0 and t < f.take_off:
        z = f.altitude * t / f.take_off
        a = 0.0
    else:
        z = f.altitude
        a = f.speed * (t - f.take_off) / radius
    pos = ROCK_CENTRE + np.array([radius * math.cos(a), radius * math.sin(a), 0.0])
    pos[2] = z
    yaw = a + math.pi  # face the rock
    q = np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])
    return pos, q


def rock_box(T_w_c: np.ndarray, cam: CameraModel) -> np.ndarray | None:
    """The image box of the rock's 3D box (xmin, ymin, xmax, ymax), or None when not fully in view."""
    corners = ROCK_CENTRE + ROCK_HALF * np.array(
        [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    Tcw = invert(T_w_c)
    pc = corners @ Tcw[:3, :3].T + Tcw[:3, 3]
    uv, front = cam.project(pc)
    if not front.all():
        return None
    box = np.array([uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max()])
    if box[0] < 10 or box[1] < 10 or box[2] > cam.width - 10 or box[3] > cam.height - 10:
        return None
    return box


def stream(f: Flight, cfg: Config | None = None, t0: float = 100.0,
           ) -> Iterator[tuple[str, object, float]]:
    """(kind, message, log_time) in log-time order: kind "pose" or "det"."""
    cam = camera()
    Tbc = T_b_c(cfg)
    items: list[tuple[float, int, str, object]] = []
    n_pose = int(f.duration * f.pose_hz)
    for i in range(n_pose + 1):
        t = i / f.pose_hz
        p, q = body_pose(t, f)
        items.append((t0 + t, 0, "pose", PoseStamped(t0 + t, p, q, "map")))
    n_det = int(f.duration * f.det_hz)
    for i in range(n_det):
        t = i / f.det_hz
        p, q = body_pose(t, f)
        box = rock_box(make_transform(p, q) @ Tbc, cam)
        boxes = np.empty((0, 4)) if box is None else box[None, :]
        det = Detections(t0 + t, boxes, np.full(len(boxes), 0.9), ("pbr",) * len(boxes))
        items.append((t0 + t + f.latency, 1, "det", det))
    items.sort(key=lambda x: (x[0], x[1]))
    for lt, _, kind, msg in items:
        yield kind, msg, lt


def quat_of(R: np.ndarray) -> np.ndarray:
    return matrix_to_quat(R)


POSE_TOPIC = "/mavros/local_position/pose"
INFO_TOPIC = "/camera/color/camera_info"
DET_TOPIC = "/darknet_ros/bounding_boxes"
TF_TOPIC = "/tf_static"
COLOR_TOPIC = "/camera/color/image_raw"
GPS_TOPIC = "/mavros/global_position/global"


def write_log(path: Path, f: Flight, fmt: str = "ros1", cfg: Config | None = None, t0: float = 100.0,
              camera_info: CameraModel | None | bool = True, tf_static: bool = True, poses: bool = True,
              detections: bool = True, images_every: int = 0, image_size: tuple[int, int] | None = None,
              extra: Callable[[Any], None] | None = None, gps: bool = True, compressed: bool = False) -> Path:
    """Write the synthetic flight as a real log with pbrmap's LogWriter.

    camera_info: True writes the true camera at 1 Hz, a CameraModel writes that
    one instead, False writes none. images_every: write a grey colour image
    with every n-th detection (of ``image_size``, default the camera's).
    ``extra(writer)`` may add messages.
    """
    from pbrcli.data import Image, Transform
    from pbrcli.io.writer import LogWriter

    cfg = cfg or Config()
    cam = camera()
    cam = CameraModel(K=cam.K, width=cam.width, height=cam.height, frame_id="camera_color_optical_frame")
    with LogWriter(path, fmt) as w:
        if tf_static:
            c = cfg.camera
            w.write_tf_static(TF_TOPIC, [Transform(t0, "base_link", "camera_color_optical_frame",
                                                   np.array(c.extrinsic_translation), np.array(c.extrinsic_quaternion))],
                              t=t0)
        if camera_info is not False:
            info = cam if camera_info is True else camera_info
            assert isinstance(info, CameraModel)
            for k in range(int(f.duration) + 1):
                w.write_camera_info(INFO_TOPIC, t0 + k, info)
        n_det = 0
        for kind, msg, lt in stream(f, cfg, t0):
            if kind == "pose" and poses:
                assert isinstance(msg, PoseStamped)
                w.write_pose(POSE_TOPIC, msg)
            elif kind == "det":
                assert isinstance(msg, Detections)
                if detections:
                    _write_darknet_late(w, msg, lt)
                n_det += 1
                if images_every and n_det % images_every == 0:
                    wh = image_size or (cam.width, cam.height)
                    w.write_image(COLOR_TOPIC + ("/compressed" if compressed else ""),
                                  Image(msg.t, np.full((wh[1], wh[0], 3), 90, np.uint8),
                                        frame_id="camera_color_optical_frame"), compressed=compressed)
        if gps:
            from pbrcli.data import GpsFix

            w.write_gps(GPS_TOPIC, GpsFix(t0 - 0.5, 0.0, 0.0, 0.0, status=-1))  # no fix yet: not the origin
            for k in range(int(f.duration)):
                w.write_gps(GPS_TOPIC, GpsFix(t0 + k, 34.6115, -112.444, 1560.0, status=0))
        if extra is not None:
            extra(w)
    return path


def _write_darknet_late(w: Any, det: Detections, log_time: float) -> None:
    """darknet_ros_msgs/BoundingBoxes stamped with the image (``det.t``) but recorded at ``log_time``,
    as a real detector's output is (LogWriter.write_detections records at the stamp)."""
    frame = "camera_color_optical_frame"
    bbs = [w.new("darknet_ros_msgs/msg/BoundingBox", probability=float(sc), xmin=int(round(b[0])),
                 ymin=int(round(b[1])), xmax=int(round(b[2])), ymax=int(round(b[3])), id=0, Class="pbr")
           for b, sc in zip(np.asarray(det.boxes).reshape(-1, 4), det.scores, strict=True)]
    msg = w.new("darknet_ros_msgs/msg/BoundingBoxes", header=w.header(log_time, frame),
                image_header=w.header(det.t, frame), bounding_boxes=bbs)
    w.write(DET_TOPIC, "darknet_ros_msgs/msg/BoundingBoxes", log_time, msg)
