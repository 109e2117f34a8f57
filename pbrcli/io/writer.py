"""Writing flight logs: :class:`LogWriter` (ROS 1 bag, ROS 2 bag in sqlite3 or MCAP, bare MCAP).

The simulator writes its flights with this, and tests write the logs they read
back. rosbags' writers do the format; this class adds pbrmap's conventions:

- atomic output: the bag (file or ROS 2 folder) is written under a temporary
  name beside the target and renamed into place on a clean ``close``; an
  exception leaves nothing behind;
- pbrcli.data objects in, standard messages out (colour rgb8 / JPEG, depth
  16UC1 millimetres / compressedDepth PNG, darknet or vision_msgs boxes);
- the shipped darknet_ros_msgs / vision_msgs definitions are written into the
  log, so any reader (pbrmap, rosbags, ROS) can decode it.

Determinism: the same calls give the same bytes in every format (rosbags
writes no wall-clock time or random ids; tests check it), except JPEG, whose
bytes depend on the OpenCV build that encodes them.
"""

from __future__ import annotations

import os
import shutil
import struct
from contextlib import ExitStack
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np

from pbrcli.data import Detections, GpsFix, Image, PoseStamped, RangeReading, Transform
from pbrcli.errors import OutputError
from pbrcli.geometry.camera import CameraModel
from pbrcli.io.atomic import atomic_path
from pbrcli.io.typestore import VISION_LAYOUTS, writer_typestore

LogFormat = Literal["ros1", "ros2-sqlite3", "ros2-mcap", "mcap"]
FORMATS: tuple[str, ...] = ("ros1", "ros2-sqlite3", "ros2-mcap", "mcap")

_BASE_DEFAULTS = {"string": "", "bool": False, "float32": 0.0, "float64": 0.0}
_NUMPY = {"uint8": np.uint8, "int8": np.int8, "uint16": np.uint16, "int16": np.int16, "uint32": np.uint32,
          "int32": np.int32, "uint64": np.uint64, "int64": np.int64, "float32": np.float32,
          "float64": np.float64, "bool": np.bool_}


class LogWriter:
    """Write a flight log atomically. Use as a context manager; messages may come in any time order.

    Parameters
    ----------
    path : the bag file (``ros1``: ``.bag``; ``mcap``: ``.mcap``) or the ROS 2 bag folder.
    fmt : "ros1", "ros2-sqlite3", "ros2-mcap" or "mcap" (a bare ROS 2 profile MCAP file).
    vision_layout : the vision_msgs layout to write ("noetic" for ROS 1 and
        "humble" for ROS 2 by default; "foxy" and "galactic" for tests of old logs).
    compression : None (default), or "bz2" / "lz4" chunks for ROS 1, "zstd" for
        ROS 2 (MCAP: zstd chunks; sqlite3: each message compressed, as rosbag2's
        message mode does).
    """

    def __init__(self, path: str | Path, fmt: str, vision_layout: str | None = None,
                 compression: str | None = None) -> None:
        if fmt not in FORMATS:
            raise ValueError(f"unknown log format {fmt!r}; expected one of {FORMATS}")
        allowed = ("bz2", "lz4") if fmt == "ros1" else ("zstd",)
        if compression is not None and compression not in allowed:
            raise ValueError(f"compression {compression!r} is not available for {fmt} (use one of {allowed})")
        self.compression = compression
        self.path = Path(path)
        self.fmt = fmt
        self.ros1 = fmt == "ros1"
        self.vision_layout = vision_layout or ("noetic" if self.ros1 else "humble")
        if self.vision_layout not in VISION_LAYOUTS:
            raise ValueError(f"unknown vision_msgs layout {self.vision_layout!r}")
        self.typestore = writer_typestore(self.ros1, self.vision_layout)
        self._stack = ExitStack()
        self._connections: dict[str, tuple[Any, str]] = {}
        self._writer: Any = None
        self._tmp: Path | None = None
        self.count = 0

    # -- life cycle -----------------------------------------------------------------
    def __enter__(self) -> LogWriter:
        self.open()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc is None:
            self.close()
        else:
            self.abort()

    def open(self) -> None:
        """Create the temporary bag; :meth:`close` moves it into place."""
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

        self._tmp = self._stack.enter_context(atomic_path(self.path))
        self._tmp.unlink()  # rosbags refuses to write over an existing path
        if self.ros1:
            self._writer = Writer1(self._tmp)
            if self.compression:
                self._writer.set_compression(Writer1.CompressionFormat[self.compression.upper()])
        else:
            # rosbags names the storage file after its folder: stage the bag as
            # <tmp>/<final name>/ so that file (and metadata.yaml) carry the final name.
            self._tmp.mkdir()
            plugin = StoragePlugin.SQLITE3 if self.fmt == "ros2-sqlite3" else StoragePlugin.MCAP
            self._writer = Writer2(self._tmp / self.path.name, version=9, storage_plugin=plugin)
            if self.compression:
                mode = CompressionMode.MESSAGE if self.fmt == "ros2-sqlite3" else CompressionMode.STORAGE
                self._writer.set_compression(mode, CompressionFormat.ZSTD)
        self._writer.open()

    def close(self) -> None:
        """Finish the bag and rename it to its final name (an existing log there is replaced)."""
        if self._writer is None:
            return
        self._writer.close()
        self._writer = None
        assert self._tmp is not None
        if not self.ros1:
            staged = self._tmp / self.path.name
            if self.fmt == "mcap":
                # a bare MCAP is the single storage file of the ROS 2 folder rosbags wrote
                inner = next(staged.glob("*.mcap"))
                folder = self._tmp.with_name(self._tmp.name + ".d")
                os.replace(self._tmp, folder)
                os.replace(folder / self.path.name / inner.name, self._tmp)
                shutil.rmtree(folder)
            else:
                for f in staged.iterdir():
                    os.replace(f, self._tmp / f.name)
                staged.rmdir()
        old = None
        if self._tmp.is_dir() and self.path.exists():
            old = self.path.with_name(f".{self.path.name}.old-pbrmap")
            try:
                os.replace(self.path, old)
            except OSError as exc:
                raise OutputError(f"cannot replace the existing log: {exc.strerror}", self.path) from exc
        self._stack.close()  # atomic_path renames the temporary into place
        if old is not None:
            shutil.rmtree(old, ignore_errors=True) if old.is_dir() else old.unlink()

    def abort(self) -> None:
        """Drop everything written (nothing appears at ``path``)."""
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.close()
            except Exception:  # noqa: S110 - the temporary is removed anyway
                pass
        if self._tmp is not None and self._tmp.is_dir():
            shutil.rmtree(self._tmp, ignore_errors=True)
        try:
            raise RuntimeError("aborted")
        except RuntimeError as exc:
            self._stack.__exit__(type(exc), exc, exc.__traceback__)

    # -- message construction --------------------------------------------------------
    def new(self, msgtype: str, **fields: Any) -> Any:
        """A message object of ``msgtype``; missing fields get zero values (field names case-insensitive)."""
        msgtype = _full(msgtype)
        defs = self.typestore.fielddefs[msgtype][1]
        given = {k.lower(): v for k, v in fields.items()}
        args = {}
        for name, desc in defs:
            args[name] = given.pop(name.lower()) if name.lower() in given else self._default(desc)
        if given:
            raise TypeError(f"{msgtype} has no field(s) {sorted(given)}")
        return self.typestore.types[msgtype](**args)

    def _default(self, desc: Any) -> Any:
        kind, spec = desc
        if kind == 1:  # base
            return _BASE_DEFAULTS.get(spec[0], 0)
        if kind == 2:  # nested message
            return self.new(spec)
        sub, size = spec
        if kind == 3 and sub[0] == 1 and sub[1][0] in _NUMPY:  # fixed numeric array
            return np.zeros(size, dtype=_NUMPY[sub[1][0]])
        if kind == 3:
            return [self._default(sub) for _ in range(size)]
        if sub[0] == 1 and sub[1][0] in _NUMPY:
            return np.zeros(0, dtype=_NUMPY[sub[1][0]])
        return []

    def header(self, t: float, frame_id: str = "") -> Any:
        """A std_msgs/Header stamped ``t`` seconds."""
        sec = int(np.floor(t))
        nsec = int(round((t - sec) * 1e9))
        if nsec >= 1_000_000_000:
            sec, nsec = sec + 1, nsec - 1_000_000_000
        stamp = self.new("builtin_interfaces/msg/Time", sec=sec, nanosec=nsec)
        return self.new("std_msgs/msg/Header", stamp=stamp, frame_id=frame_id)

    # -- writing -----------------------------------------------------------------------
    def write(self, topic: str, msgtype: str, t: float, msg: Any) -> None:
        """Serialize ``msg`` and store it on ``topic`` at log time ``t`` (s)."""
        if self._writer is None:
            raise RuntimeError("LogWriter is not open")
        msgtype = _full(msgtype)
        conn = self._connections.get(topic)
        if conn is None:
            latching = {"latching": 1} if self.ros1 and topic.endswith("tf_static") else {}
            conn = (self._writer.add_connection(topic, msgtype, typestore=self.typestore, **latching), msgtype)
            self._connections[topic] = conn
        elif conn[1] != msgtype:
            raise ValueError(f"topic {topic} already carries {conn[1]}, not {msgtype}")
        raw = self.typestore.serialize_ros1(msg, msgtype) if self.ros1 else self.typestore.serialize_cdr(msg, msgtype)
        self._writer.write(conn[0], int(round(t * 1e9)), raw)
        self.count += 1

    def write_image(self, topic: str, image: Image, compressed: bool = False, encoding: str | None = None,
                    compression_format: str = "jpeg") -> None:
        """Write an :class:`Image` at its stamp.

        Colour (H, W, 3) uint8 RGB as ``sensor_msgs/Image`` in ``encoding``
        (rgb8 default; bgr8, rgba8, bgra8, mono8) or, compressed, a
        CompressedImage (``compression_format`` "jpeg" or "png"). Depth
        (float32 m) as 16UC1 millimetres (default) or 32FC1 metres, or,
        compressed, ``compressedDepth`` PNG of the millimetres.
        """
        h, w = image.height, image.width
        header = self.header(image.t, image.frame_id)
        if image.is_depth:
            depth = np.nan_to_num(np.asarray(image.pixels, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
            if encoding == "32FC1" and not compressed:
                data = np.ascontiguousarray(depth, dtype="<f4").view(np.uint8).reshape(-1)
                msg = self.new("sensor_msgs/msg/Image", header=header, height=h, width=w, encoding="32FC1",
                               step=w * 4, data=data)
                return self.write(topic, "sensor_msgs/msg/Image", image.t, msg)
            mm = np.clip(np.round(depth * 1000.0), 0, 65535).astype("<u2")
            if compressed:
                import cv2

                ok, png = cv2.imencode(".png", mm)
                if not ok:
                    raise ValueError("PNG encoding failed")
                payload = struct.pack("<iff", 0, 0.0, 0.0) + png.tobytes()
                msg = self.new("sensor_msgs/msg/CompressedImage", header=header,
                               format="16UC1; compressedDepth png", data=np.frombuffer(payload, dtype=np.uint8))
                return self.write(topic, "sensor_msgs/msg/CompressedImage", image.t, msg)
            msg = self.new("sensor_msgs/msg/Image", header=header, height=h, width=w, encoding="16UC1",
                           step=w * 2, data=mm.view(np.uint8).reshape(-1))
            return self.write(topic, "sensor_msgs/msg/Image", image.t, msg)
        rgb = np.ascontiguousarray(np.asarray(image.pixels, dtype=np.uint8)[:, :, :3])
        if compressed:
            import cv2

            ext = ".png" if compression_format == "png" else ".jpg"
            ok, buf = cv2.imencode(ext, rgb[:, :, ::-1])
            if not ok:
                raise ValueError(f"{compression_format} encoding failed")
            fmt = "rgb8; png compressed bgr8" if ext == ".png" else "rgb8; jpeg compressed bgr8"
            msg = self.new("sensor_msgs/msg/CompressedImage", header=header, format=fmt,
                           data=np.frombuffer(buf.tobytes(), dtype=np.uint8))
            return self.write(topic, "sensor_msgs/msg/CompressedImage", image.t, msg)
        enc = encoding or "rgb8"
        pix = _colour_as(rgb, enc)
        channels = 1 if pix.ndim == 2 else pix.shape[2]
        msg = self.new("sensor_msgs/msg/Image", header=header, height=h, width=w, encoding=enc,
                       step=w * channels, data=pix.reshape(-1))
        self.write(topic, "sensor_msgs/msg/Image", image.t, msg)

    def write_camera_info(self, topic: str, t: float, camera: CameraModel) -> None:
        """``sensor_msgs/CameraInfo`` (K, D plumb-bob, R = I, P = [K | 0]) stamped ``t``."""
        K = np.asarray(camera.K, dtype=np.float64)
        P = np.zeros((3, 4))
        P[:, :3] = K
        D = np.asarray(camera.distortion, dtype=np.float64).ravel()
        model = "rational_polynomial" if D.size == 8 else "plumb_bob"
        msg = self.new("sensor_msgs/msg/CameraInfo", header=self.header(t, camera.frame_id), height=camera.height,
                       width=camera.width, distortion_model=model, d=D, k=K.ravel(),
                       r=np.eye(3).ravel(), p=P.ravel())
        self.write(topic, "sensor_msgs/msg/CameraInfo", t, msg)

    def write_pose(self, topic: str, pose: PoseStamped) -> None:
        """``geometry_msgs/PoseStamped`` at the pose's stamp (frame ``map`` when it has none)."""
        msg = self.new("geometry_msgs/msg/PoseStamped", header=self.header(pose.t, pose.frame_id or "map"),
                       pose=self._pose(pose.position, pose.orientation))
        self.write(topic, "geometry_msgs/msg/PoseStamped", pose.t, msg)

    def _pose(self, position: Any, q: Any) -> Any:
        p, o = np.asarray(position, dtype=float), np.asarray(q, dtype=float)
        return self.new("geometry_msgs/msg/Pose",
                        position=self.new("geometry_msgs/msg/Point", x=p[0], y=p[1], z=p[2]),
                        orientation=self.new("geometry_msgs/msg/Quaternion", x=o[0], y=o[1], z=o[2], w=o[3]))

    def write_gps(self, topic: str, fix: GpsFix) -> None:
        """``sensor_msgs/NavSatFix`` (GPS service) at the fix's stamp."""
        status = self.new("sensor_msgs/msg/NavSatStatus", status=fix.status, service=1)
        msg = self.new("sensor_msgs/msg/NavSatFix", header=self.header(fix.t, "gps"), status=status,
                       latitude=fix.latitude, longitude=fix.longitude, altitude=fix.altitude)
        self.write(topic, "sensor_msgs/msg/NavSatFix", fix.t, msg)

    def write_range(self, topic: str, reading: RangeReading, log_time: float | None = None) -> None:
        """``sensor_msgs/Range`` stamped ``reading.t`` (radiation type INFRARED, as laser rangefinders report)."""
        msg = self.new("sensor_msgs/msg/Range", header=self.header(reading.t, reading.frame_id), radiation_type=1,
                       field_of_view=0.05, min_range=reading.min_range, max_range=reading.max_range,
                       range=reading.range)
        self.write(topic, "sensor_msgs/msg/Range", reading.t if log_time is None else log_time, msg)

    def write_tf_static(self, topic: str, transforms: list[Transform], t: float | None = None) -> None:
        """``tf2_msgs/TFMessage`` holding every transform (ROS 1: a latched connection)."""
        items = []
        for tr in transforms:
            tt, q = np.asarray(tr.translation, dtype=float), np.asarray(tr.rotation, dtype=float)
            items.append(self.new(
                "geometry_msgs/msg/TransformStamped", header=self.header(tr.t, tr.parent), child_frame_id=tr.child,
                transform=self.new("geometry_msgs/msg/Transform",
                                   translation=self.new("geometry_msgs/msg/Vector3", x=tt[0], y=tt[1], z=tt[2]),
                                   rotation=self.new("geometry_msgs/msg/Quaternion", x=q[0], y=q[1], z=q[2], w=q[3]))))
        stamp = t if t is not None else min((tr.t for tr in transforms), default=0.0)
        self.write(topic, "tf2_msgs/msg/TFMessage", stamp, self.new("tf2_msgs/msg/TFMessage", transforms=items))

    def write_detections(self, topic: str, det: Detections, family: str = "darknet") -> None:
        """Boxes as ``darknet_ros_msgs/BoundingBoxes`` (pixel corners rounded to integers,
        ``image_header`` = the image stamp) or ``vision_msgs/Detection2DArray`` (centre and size,
        in this writer's vision_msgs layout)."""
        boxes = np.asarray(det.boxes, dtype=float).reshape(-1, 4)
        labels = list(det.labels) + ["pbr"] * (len(boxes) - len(det.labels))
        if family == "darknet":
            bbs = [self.new("darknet_ros_msgs/msg/BoundingBox", probability=float(s), xmin=int(round(b[0])),
                            ymin=int(round(b[1])), xmax=int(round(b[2])), ymax=int(round(b[3])), id=0, Class=lab)
                   for b, s, lab in zip(boxes, det.scores, labels, strict=True)]
            msg = self.new("darknet_ros_msgs/msg/BoundingBoxes", header=self.header(det.t, det.frame_id),
                           image_header=self.header(det.t, det.frame_id), bounding_boxes=bbs)
            return self.write(topic, "darknet_ros_msgs/msg/BoundingBoxes", det.t, msg)
        if family != "vision_msgs":
            raise ValueError(f"unknown detection family {family!r}")
        dets = [self._detection2d(det.t, det.frame_id, b, float(s), lab)
                for b, s, lab in zip(boxes, det.scores, labels, strict=True)]
        msg = self.new("vision_msgs/msg/Detection2DArray", header=self.header(det.t, det.frame_id), detections=dets)
        self.write(topic, "vision_msgs/msg/Detection2DArray", det.t, msg)

    def _detection2d(self, t: float, frame: str, b: Any, score: float, label: str) -> Any:
        cx, cy, sx, sy = (b[0] + b[2]) / 2, (b[1] + b[3]) / 2, b[2] - b[0], b[3] - b[1]
        layout = self.vision_layout
        if layout == "humble":
            centre = self.new("vision_msgs/msg/Pose2D", position=self.new("vision_msgs/msg/Point2D", x=cx, y=cy))
        else:
            centre = self.new("geometry_msgs/msg/Pose2D", x=cx, y=cy)
        bbox = self.new("vision_msgs/msg/BoundingBox2D", center=centre, size_x=sx, size_y=sy)
        if layout in ("galactic", "humble"):
            hyp = self.new("vision_msgs/msg/ObjectHypothesisWithPose",
                           hypothesis=self.new("vision_msgs/msg/ObjectHypothesis", class_id=label, score=score))
        elif layout == "foxy":
            hyp = self.new("vision_msgs/msg/ObjectHypothesisWithPose", id=label, score=score)
        else:  # noetic: integer class ids
            hyp = self.new("vision_msgs/msg/ObjectHypothesisWithPose", id=int(label) if label.isdigit() else 0,
                           score=score)
        return self.new("vision_msgs/msg/Detection2D", header=self.header(t, frame), results=[hyp], bbox=bbox)


def _full(msgtype: str) -> str:
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


def _colour_as(rgb: np.ndarray, enc: str) -> np.ndarray:
    if enc == "rgb8":
        return rgb
    if enc == "bgr8":
        return np.ascontiguousarray(rgb[:, :, ::-1])
    if enc in ("rgba8", "bgra8"):
        c = rgb if enc == "rgba8" else rgb[:, :, ::-1]
        return np.ascontiguousarray(np.concatenate([c, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2))
    if enc == "mono8":
        return np.ascontiguousarray(rgb.mean(axis=2).round().astype(np.uint8))
    raise ValueError(f"cannot write colour as {enc!r}")
