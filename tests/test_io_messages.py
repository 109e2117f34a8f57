"""Conversions of decoded messages: every image encoding, CameraInfo spellings, poses, TF, GPS, boxes."""

from __future__ import annotations

import sqlite3
import struct
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_io_fixtures import (
    CAMERA,
    COLOR,
    COLOR_INFO,
    DEPTH,
    DETS,
    TF_STATIC,
    colour_frame,
    depth_frame,
    write_flight,
)

from pbrcli.data import Detections, Image, PoseStamped, Transform
from pbrcli.errors import BadMessage
from pbrcli.geometry.se3 import make_transform
from pbrcli.io import messages as conv
from pbrcli.io.logs import LogWarning, open_log
from pbrcli.io.writer import LogWriter

ROS2 = LogWriter("/nonexistent/unused", "ros2-mcap")  # only its message factory is used
ROS1 = LogWriter("/nonexistent/unused.bag", "ros1")


def raw_image(enc: str, pixels: np.ndarray, *, pad: int = 0, big: bool = False, w: LogWriter = ROS2) -> object:
    h, wd = pixels.shape[:2]
    px = pixels.astype(pixels.dtype.newbyteorder(">" if big else "<"), copy=True)
    rows = px.reshape(h, -1).view(np.uint8).reshape(h, -1)
    rows = np.concatenate([rows, np.full((h, pad), 0xAB, np.uint8)], axis=1)
    return w.new("sensor_msgs/msg/Image", header=w.header(12.5, "cam"), height=h, width=wd, encoding=enc,
                 is_bigendian=int(big), step=rows.shape[1], data=rows.reshape(-1))


@pytest.mark.parametrize("enc", ["rgb8", "bgr8", "rgba8", "bgra8", "mono8"])
@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
def test_colour_encodings_round_trip_through_a_log(tmp_path: Path, enc: str, fmt: str) -> None:
    path = write_flight(tmp_path / "f", fmt, n=2, color_encoding=enc)
    with open_log(path) as log:
        imgs = [conv.to_image(m.decode(), m.msgtype) for m in log.messages([COLOR])]
    for i, img in enumerate(imgs):
        assert img.source_encoding == enc and img.pixels.shape == (48, 64, 3) and img.pixels.dtype == np.uint8
        want = colour_frame(i)
        if enc == "mono8":
            want = np.repeat(want.mean(axis=2).round().astype(np.uint8)[:, :, None], 3, axis=2)
        np.testing.assert_array_equal(img.pixels, want)


@pytest.mark.parametrize("enc", ["16UC1", "32FC1"])
def test_depth_encodings_round_trip(tmp_path: Path, enc: str) -> None:
    path = write_flight(tmp_path / "f", "ros2-sqlite3", n=2, depth_encoding=enc)
    with open_log(path) as log:
        imgs = [conv.to_image(m.decode(), m.msgtype) for m in log.messages([DEPTH])]
    for i, img in enumerate(imgs):
        assert img.is_depth and img.pixels.dtype == np.float32 and img.source_encoding == enc
        np.testing.assert_allclose(img.pixels, depth_frame(i), atol=1e-6)


def test_row_padding_and_big_endian() -> None:
    rgb = colour_frame(3)
    img = conv.to_image(raw_image("rgb8", rgb, pad=7), "sensor_msgs/msg/Image")
    np.testing.assert_array_equal(img.pixels, rgb)
    assert img.t == pytest.approx(12.5) and img.frame_id == "cam"
    mm = (depth_frame(1) * 1000).round().astype(np.uint16)
    for big in (False, True):
        d = conv.to_image(raw_image("16UC1", mm, pad=4, big=big), "sensor_msgs/Image")
        np.testing.assert_allclose(d.pixels, depth_frame(1), atol=1e-6)
        f = conv.to_image(raw_image("32FC1", depth_frame(2), pad=8, big=big), "sensor_msgs/msg/Image")
        np.testing.assert_array_equal(f.pixels, depth_frame(2))
    # ROS 1 spelling of the same message converts the same way
    np.testing.assert_array_equal(conv.to_image(raw_image("bgr8", rgb[:, :, ::-1], w=ROS1), "sensor_msgs/Image").pixels, rgb)


def test_compressed_colour_jpeg_and_png(tmp_path: Path) -> None:
    path = write_flight(tmp_path / "f", "ros1", n=2, compressed=True)
    with open_log(path) as log:
        assert log.topics[COLOR].msgtype == "sensor_msgs/msg/CompressedImage"
        jpgs = [conv.to_image(m.decode(), m.msgtype) for m in log.messages([COLOR])]
        depths = [conv.to_image(m.decode(), m.msgtype) for m in log.messages([DEPTH])]
    for i, img in enumerate(jpgs):
        assert img.pixels.shape == (48, 64, 3)
        # JPEG is lossy; the channel order must still be RGB (channel means differ a lot here)
        assert np.abs(img.pixels.astype(int) - colour_frame(i)).mean() < 6
    for i, d in enumerate(depths):  # compressedDepth PNG of millimetres: lossless
        assert d.is_depth
        np.testing.assert_allclose(d.pixels, depth_frame(i), atol=1e-6)
    ok, png = cv2.imencode(".png", colour_frame(4)[:, :, ::-1])
    msg = ROS2.new("sensor_msgs/msg/CompressedImage", header=ROS2.header(1.0), format="png",
                   data=np.frombuffer(png.tobytes(), np.uint8))
    np.testing.assert_array_equal(conv.to_image(msg, "sensor_msgs/msg/CompressedImage").pixels, colour_frame(4))


def test_compressed_depth_32fc1_inverse_depth_and_headerless() -> None:
    depth = depth_frame(0)
    a, b = 100.0, 10.0  # image_transport: q = a / d + b
    q = np.where(depth > 0, a / np.where(depth > 0, depth, 1) + b, 0).round().astype(np.uint16)
    ok, png = cv2.imencode(".png", q)
    payload = struct.pack("<iff", 0, a, b) + png.tobytes()
    msg = ROS2.new("sensor_msgs/msg/CompressedImage", header=ROS2.header(1.0),
                   format="32FC1; compressedDepth", data=np.frombuffer(payload, np.uint8))
    d = conv.to_image(msg, "sensor_msgs/msg/CompressedImage").pixels
    valid = depth > 0
    assert np.all(d[~valid] == 0)
    # rounding q by at most 1/2 moves d = a / (q - b) by at most d^2 / (2a - d)
    dv = depth[valid]
    assert np.all(np.abs(d[valid] - dv) <= dv**2 / (2 * a - dv) + 1e-5)
    mm = (depth * 1000).round().astype(np.uint16)
    ok, png = cv2.imencode(".png", mm)
    old = ROS2.new("sensor_msgs/msg/CompressedImage", header=ROS2.header(1.0), format="16UC1; compressedDepth",
                   data=np.frombuffer(png.tobytes(), np.uint8))
    np.testing.assert_allclose(conv.to_image(old, "sensor_msgs/msg/CompressedImage").pixels, depth, atol=1e-6)


@pytest.mark.parametrize("case", ["encoding", "short", "step", "jpeg", "cdepth", "type", "empty"])
def test_bad_images_raise_bad_message(case: str) -> None:
    rgb = colour_frame(0)
    msgtype = "sensor_msgs/msg/Image"
    if case == "encoding":
        msg = raw_image("yuv422_weird", rgb)
    elif case == "short":
        msg = raw_image("rgb8", rgb)
        msg.data = msg.data[:-10]
    elif case == "step":
        msg = raw_image("rgb8", rgb)
        msg.step = 10
    elif case in ("jpeg", "cdepth"):
        msgtype = "sensor_msgs/msg/CompressedImage"
        msg = ROS2.new(msgtype, header=ROS2.header(1.0), format="jpeg" if case == "jpeg" else "16UC1; compressedDepth",
                       data=np.frombuffer(b"\xff\xd8garbage" * 20, np.uint8))
    elif case == "empty":
        msgtype = "sensor_msgs/msg/CompressedImage"
        msg = ROS2.new(msgtype, header=ROS2.header(1.0), format="jpeg", data=np.zeros(0, np.uint8))
    else:
        msg, msgtype = raw_image("rgb8", rgb), "sensor_msgs/msg/PointCloud2"
    with pytest.raises(BadMessage):
        conv.to_image(msg, msgtype)


@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
def test_camera_info_both_spellings(tmp_path: Path, fmt: str) -> None:
    path = write_flight(tmp_path / "f", fmt, n=1)
    with open_log(path) as log:
        obj = next(iter(log.messages([COLOR_INFO]))).decode()
    assert hasattr(obj, "K" if fmt == "ros1" else "k")
    cam = conv.to_camera_model(obj)
    np.testing.assert_array_equal(cam.K, CAMERA.K)
    np.testing.assert_array_equal(cam.distortion, CAMERA.distortion)
    assert (cam.width, cam.height, cam.frame_id) == (64, 48, CAMERA.frame_id)


def test_camera_info_bad_values_and_p_fallback() -> None:
    P = np.array([[40.0, 0, 30, 0], [0, 41.0, 20, 0], [0, 0, 1, 0]])
    msg = ROS1.new("sensor_msgs/msg/CameraInfo", header=ROS1.header(0.0), width=64, height=48, P=P.ravel())
    np.testing.assert_array_equal(conv.to_camera_model(msg).K, P[:, :3])
    zero = ROS2.new("sensor_msgs/msg/CameraInfo", header=ROS2.header(0.0), width=64, height=48)
    with pytest.raises(BadMessage, match="focal"):
        conv.to_camera_model(zero)
    fisheye = ROS2.new("sensor_msgs/msg/CameraInfo", header=ROS2.header(0.0), width=64, height=48,
                       k=CAMERA.K.ravel(), d=np.array([0.1, 0.0, 0.0, 0.0]), distortion_model="equidistant")
    with pytest.raises(BadMessage, match="equidistant"):
        conv.to_camera_model(fisheye)
    nosize = ROS2.new("sensor_msgs/msg/CameraInfo", header=ROS2.header(0.0), k=CAMERA.K.ravel())
    with pytest.raises(BadMessage, match="size"):
        conv.to_camera_model(nosize)


def _pose_parts(w: LogWriter, q: tuple[float, ...]) -> object:
    return w._pose([1.0, 2.0, 3.0], q)


@pytest.mark.parametrize("msgtype", ["geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
                                     "nav_msgs/msg/Odometry", "geometry_msgs/msg/TransformStamped"])
def test_pose_types(msgtype: str) -> None:
    w = ROS2
    q = (0.0, 0.0, 2.0, 0.0)  # not unit: must come back normalised
    hdr = w.header(3.25, "/map")
    pose = _pose_parts(w, q)
    if msgtype.endswith("PoseStamped"):
        msg = w.new(msgtype, header=hdr, pose=pose)
    elif msgtype.endswith("Odometry"):
        msg = w.new(msgtype, header=hdr, pose=w.new("geometry_msgs/msg/PoseWithCovariance", pose=pose))
    elif msgtype.endswith("Covariance" + "Stamped"):
        msg = w.new(msgtype, header=hdr, pose=w.new("geometry_msgs/msg/PoseWithCovariance", pose=pose))
    else:
        msg = w.new(msgtype, header=hdr, transform=w.new(
            "geometry_msgs/msg/Transform", translation=w.new("geometry_msgs/msg/Vector3", x=1.0, y=2.0, z=3.0),
            rotation=w.new("geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=2.0, w=0.0)))
    p = conv.to_pose(msg, msgtype)
    assert p.t == pytest.approx(3.25) and p.frame_id == "map"
    np.testing.assert_array_equal(p.position, [1, 2, 3])
    np.testing.assert_array_equal(p.orientation, [0, 0, 1, 0])


def test_bad_poses() -> None:
    w = ROS2
    zero = w.new("geometry_msgs/msg/PoseStamped", header=w.header(1.0), pose=_pose_parts(w, (0.0, 0.0, 0.0, 0.0)))
    with pytest.raises(BadMessage, match="quaternion"):
        conv.to_pose(zero, "geometry_msgs/msg/PoseStamped")
    nan = w.new("geometry_msgs/msg/PoseStamped", header=w.header(1.0), pose=w._pose([np.nan, 0, 0], (0, 0, 0, 1.0)))
    with pytest.raises(BadMessage, match="finite"):
        conv.to_pose(nan, "geometry_msgs/msg/PoseStamped")
    with pytest.raises(BadMessage):
        conv.to_pose(nan, "sensor_msgs/msg/Imu")


def test_tf_static_chains_to_the_camera_extrinsic(tmp_path: Path) -> None:
    path = write_flight(tmp_path / "f", "ros1", n=1)
    with open_log(path) as log:
        trs = conv.to_transforms(next(iter(log.messages([TF_STATIC]))).decode())
    assert [(t.parent, t.child) for t in trs] == [("base_link", "camera_link"), ("camera_link", "camera_color_optical_frame")]
    got = conv.camera_extrinsic(trs, ["base_link_frd", "base_link"], "camera_color_optical_frame")
    assert got is not None
    T_b_c, body = got
    want = make_transform(trs[0].translation, trs[0].rotation) @ make_transform(trs[1].translation, trs[1].rotation)
    assert body == "base_link"
    np.testing.assert_allclose(T_b_c, want, atol=1e-12)
    # walking the tree from the other side (camera as parent) inverts edges correctly
    rev = [Transform(0.0, "camera_color_optical_frame", "base_link", np.array([1.0, 2, 3]), np.array([0, 0, 0.6, 0.8]))]
    T, _ = conv.camera_extrinsic(rev, ["base_link"], "camera_color_optical_frame") or (None, "")
    assert T is not None
    np.testing.assert_allclose(T @ make_transform(rev[0].translation, rev[0].rotation), np.eye(4), atol=1e-12)
    assert conv.camera_extrinsic(trs, ["odom"], "camera_color_optical_frame") is None


def test_gps_conversion_and_bad_fix() -> None:
    w = ROS2
    st = w.new("sensor_msgs/msg/NavSatStatus", status=-1, service=1)
    fix = w.new("sensor_msgs/msg/NavSatFix", header=w.header(5.0), status=st, latitude=34.5, longitude=-112.25,
                altitude=1601.5)
    g = conv.to_gps(fix)
    assert (g.t, g.latitude, g.longitude, g.altitude, g.status) == (5.0, 34.5, -112.25, 1601.5, -1)
    fix.latitude = float("nan")
    with pytest.raises(BadMessage):
        conv.to_gps(fix)
    fix.latitude = 95.0
    with pytest.raises(BadMessage):
        conv.to_gps(fix)


def test_range_conversion_keeps_rep117_infinities_and_refuses_nan() -> None:
    w = ROS2
    msg = w.new("sensor_msgs/msg/Range", header=w.header(3.5, "lidar"), radiation_type=1, field_of_view=0.05,
                min_range=0.1, max_range=40.0, range=7.25)
    r = conv.to_range(msg)
    assert (r.t, r.range, r.min_range, r.max_range, r.frame_id, r.valid) == (3.5, 7.25, 0.1, 40.0, "lidar", True)
    msg.range = float("inf")  # no return within max_range: a reading, but of no distance
    assert not conv.to_range(msg).valid
    msg.range = float("nan")
    with pytest.raises(BadMessage, match="NaN"):
        conv.to_range(msg)
    msg.range, msg.max_range = 1.0, 0.05
    with pytest.raises(BadMessage, match="limits"):
        conv.to_range(msg)


BOXES = np.array([[10.0, 12.0, 30.0, 40.0], [1.0, 2.0, 5.0, 9.0]])


@pytest.mark.parametrize(("fmt", "family", "layout"), [
    ("ros1", "darknet", None), ("ros2-mcap", "darknet", None), ("ros1", "vision_msgs", "noetic"),
    ("ros2-mcap", "vision_msgs", "foxy"), ("ros2-mcap", "vision_msgs", "galactic"),
    ("ros2-sqlite3", "vision_msgs", "humble"), ("mcap", "vision_msgs", "humble")])
def test_detections_both_families_every_layout(tmp_path: Path, fmt: str, family: str, layout: str | None) -> None:
    path = write_flight(tmp_path / "f", fmt, n=2, family=family, vision_layout=layout)
    with open_log(path) as log:
        dets = [conv.to_detections(m.decode(), m.msgtype) for m in log.messages([DETS])]
        assert log.topics[DETS].msgtype.endswith("BoundingBoxes" if family == "darknet" else "Detection2DArray")
    assert [len(d) for d in dets] == [1, 2]
    d = dets[1]
    np.testing.assert_allclose(d.boxes, [[11.0, 12.0, 31.0, 40.0], BOXES[1]])
    np.testing.assert_allclose(d.scores, [0.9, 0.4])
    assert d.t == pytest.approx(1_700_000_000.101)
    if layout != "noetic":  # noetic hypotheses carry integer ids only
        assert d.labels == ("pbr", "7")


def test_darknet_stamp_prefers_image_header() -> None:
    w = ROS1
    with_img = w.new("darknet_ros_msgs/msg/BoundingBoxes", header=w.header(9.0), image_header=w.header(8.5))
    assert conv.to_detections(with_img, "darknet_ros_msgs/BoundingBoxes").t == 8.5
    no_img = w.new("darknet_ros_msgs/msg/BoundingBoxes", header=w.header(9.0))
    assert conv.to_detections(no_img, "darknet_ros_msgs/msg/BoundingBoxes").t == 9.0


def test_bad_boxes() -> None:
    w = ROS1
    inv = w.new("darknet_ros_msgs/msg/BoundingBoxes", header=w.header(1.0), bounding_boxes=[
        w.new("darknet_ros_msgs/msg/BoundingBox", probability=0.5, xmin=30, ymin=2, xmax=10, ymax=20)])
    with pytest.raises(BadMessage, match="inverted"):
        conv.to_detections(inv, "darknet_ros_msgs/msg/BoundingBoxes")
    nan = w.new("darknet_ros_msgs/msg/BoundingBoxes", header=w.header(1.0), bounding_boxes=[
        w.new("darknet_ros_msgs/msg/BoundingBox", probability=float("nan"), xmin=1, ymin=2, xmax=10, ymax=20)])
    with pytest.raises(BadMessage, match="finite"):
        conv.to_detections(nan, "darknet_ros_msgs/msg/BoundingBoxes")
    with pytest.raises(BadMessage, match="not a detection type"):
        conv.to_detections(nan, "drogone_msgs/msg/TargetDetection")


def test_vision_msgs_without_stored_definition_guesses_the_layout(tmp_path: Path) -> None:
    # A sqlite3 bag without definitions, vision_msgs in the foxy layout, metadata naming no distro:
    # the default (humble) layout does not fit the bytes, the foxy one does. (Galactic and Humble
    # serialize identically: Humble's vision_msgs/Pose2D has the bytes of geometry_msgs/Pose2D.)
    path = write_flight(tmp_path / "f", "ros2-sqlite3", n=2, family="vision_msgs", vision_layout="foxy")
    db = sqlite3.connect(next(path.glob("*.db3")))
    db.execute("DELETE FROM message_definitions")
    db.commit()
    db.close()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with open_log(path) as log:
            dets = [conv.to_detections(m.decode(), m.msgtype) for m in log.messages([DETS])]
    assert [len(d) for d in dets] == [1, 2] and dets[1].labels == ("pbr", "7")
    assert any(issubclass(w.category, LogWarning) and "foxy layout" in str(w.message) for w in caught)


def test_writer_builds_messages_with_defaults() -> None:
    msg = ROS2.new("sensor_msgs/msg/CameraInfo", K=np.eye(3).ravel())  # case-insensitive field names
    assert msg.k[0] == 1.0 and msg.width == 0 and msg.header.frame_id == ""
    with pytest.raises(TypeError, match="no field"):
        ROS2.new("sensor_msgs/msg/CameraInfo", nonsense=1)
    img = Image(1.0, colour_frame(0))
    det = Detections(1.0, BOXES, np.array([0.5, 0.6]))
    assert img.width == 64 and len(det) == 2 and PoseStamped(0.0, np.zeros(3), np.zeros(4)).t == 0.0


@settings(max_examples=60, deadline=None)
@given(h=st.integers(1, 9), w=st.integers(1, 9), pad=st.integers(0, 9), big=st.booleans(),
       enc=st.sampled_from(["rgb8", "bgr8", "rgba8", "bgra8", "mono8", "16UC1", "32FC1"]), seed=st.integers(0, 99))
def test_raw_images_round_trip_any_size_padding_endianness(h: int, w: int, pad: int, big: bool, enc: str,
                                                           seed: int) -> None:
    rng = np.random.default_rng(seed)
    if enc in ("16UC1", "32FC1"):
        mm = rng.integers(0, 65535, (h, w)).astype(np.uint16)
        pix = mm if enc == "16UC1" else (mm / 1000.0).astype(np.float32)
        img = conv.to_image(raw_image(enc, pix, pad=pad, big=big), "sensor_msgs/msg/Image")
        assert img.is_depth and img.pixels.dtype == np.float32
        np.testing.assert_allclose(img.pixels, mm.astype(np.float32) * np.float32(0.001), rtol=1e-6)
        return
    channels = {"mono8": 1, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}[enc]
    pix = rng.integers(0, 256, (h, w, channels) if channels > 1 else (h, w)).astype(np.uint8)
    img = conv.to_image(raw_image(enc, pix, pad=pad), "sensor_msgs/msg/Image")
    assert img.pixels.shape == (h, w, 3) and img.pixels.dtype == np.uint8
    if channels == 1:
        want = np.repeat(pix[:, :, None], 3, axis=2)
    elif enc.startswith("bgr"):
        want = pix[:, :, 2::-1]
    else:
        want = pix[:, :, :3]
    np.testing.assert_array_equal(img.pixels, want)


@settings(max_examples=80, deadline=None)
@given(vals=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=12, max_size=12),
       size=st.integers(-5, 5))
def test_conversions_raise_only_bad_message_on_any_values(vals: list[float], size: int) -> None:
    w = ROS2
    cases = [
        (conv.to_camera_model, (w.new("sensor_msgs/msg/CameraInfo", header=w.header(1.0), width=max(size, 0),
                                      height=max(size, 0), k=np.array(vals[:9]), d=np.array(vals[9:12])),)),
        (conv.to_pose, (w.new("geometry_msgs/msg/PoseStamped", header=w.header(1.0),
                              pose=w._pose(vals[:3], vals[3:7])), "geometry_msgs/msg/PoseStamped")),
        (conv.to_gps, (w.new("sensor_msgs/msg/NavSatFix", header=w.header(1.0), latitude=vals[0],
                             longitude=vals[1], altitude=vals[2]),)),
        (conv.to_detections, (w.new("vision_msgs/msg/Detection2DArray", header=w.header(1.0), detections=[
            w._detection2d(1.0, "", np.array(vals[:4]), vals[4], "x")]), "vision_msgs/msg/Detection2DArray")),
    ]
    for fn, args in cases:
        try:
            out = fn(*args)  # type: ignore[operator]
        except BadMessage:
            continue
        for arr in (getattr(out, "K", None), getattr(out, "position", None), getattr(out, "boxes", None)):
            if arr is not None:
                assert np.all(np.isfinite(arr))
        if hasattr(out, "orientation"):
            assert np.linalg.norm(out.orientation) == pytest.approx(1.0)
