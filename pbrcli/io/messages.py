"""Conversions from decoded ROS messages to pbrmap's plain data (:mod:`pbrcli.data`).

Each function takes a message object as :meth:`LogMessage.decode` returns it
(rosbags dataclasses; ROS 1 and ROS 2 spellings both accepted) and returns a
frozen dataclass of numpy arrays. Stamps are header stamps in seconds
(``sec + nanosec * 1e-9``). Any value that cannot be used (NaN, zero-norm
quaternion, zero focal length, unknown encoding, inverted box...) raises
:class:`~pbrcli.errors.BadMessage` with a short reason, and nothing else:
stages count and skip such messages.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from pbrcli.data import Detections, GpsFix, PoseStamped, RangeReading, Transform
from pbrcli.errors import BadMessage
from pbrcli.geometry.camera import CameraModel
from pbrcli.io.messages_images import frame_of, stamp_of, to_image

__all__ = ["camera_extrinsic", "stamp_of", "to_camera_model", "to_detections", "to_gps", "to_image",
           "to_pose", "to_range", "to_transforms", "type_name"]

FloatArray = np.ndarray


def type_name(msgtype: str) -> str:
    """``pkg/msg/Name`` or ``pkg/Name`` -> ``pkg/Name`` (the spelling-independent key)."""
    parts = msgtype.split("/")
    return f"{parts[0]}/{parts[-1]}" if len(parts) >= 2 else msgtype


def _vec(v: Any, names: str = "xyz") -> FloatArray:
    return np.array([float(getattr(v, n)) for n in names], dtype=float)


def _unit_quaternion(q: Any, what: str) -> FloatArray:
    """A quaternion x, y, z, w normalised; BadMessage when not finite or of zero norm."""
    arr = _vec(q, "xyzw")
    with np.errstate(over="ignore"):
        norm = float(np.linalg.norm(arr))
    if not (np.all(np.isfinite(arr)) and np.isfinite(norm)) or norm < 1e-6:
        raise BadMessage(f"{what}: quaternion is not finite or has zero norm")
    return arr / norm


def _finite(arr: FloatArray, what: str) -> FloatArray:
    if not np.all(np.isfinite(arr)):
        raise BadMessage(f"{what}: value is not finite")
    return arr


def to_pose(msg: Any, msgtype: str) -> PoseStamped:
    """Vehicle pose from PoseStamped, PoseWithCovarianceStamped, Odometry or TransformStamped.

    Position in metres in the header's frame; the quaternion (x, y, z, w) is
    normalised. Raises BadMessage for another type or a non-finite/zero-norm value.
    """
    name = type_name(msgtype)
    try:
        if name == "geometry_msgs/PoseStamped":
            pose = msg.pose
        elif name in ("geometry_msgs/PoseWithCovarianceStamped", "nav_msgs/Odometry"):
            pose = msg.pose.pose
        elif name == "geometry_msgs/TransformStamped":
            tr = msg.transform
            return PoseStamped(stamp_of(msg.header), _finite(_vec(tr.translation), name),
                               _unit_quaternion(tr.rotation, name), frame_of(msg.header))
        else:
            raise BadMessage(f"{msgtype} is not a pose type")
        return PoseStamped(stamp_of(msg.header), _finite(_vec(pose.position), name),
                           _unit_quaternion(pose.orientation, name), frame_of(msg.header))
    except AttributeError as exc:
        raise BadMessage(f"{msgtype}: missing field ({exc})") from None


def to_transforms(msg: Any) -> list[Transform]:
    """Every transform of a ``tf2_msgs/TFMessage`` (or ROS 1 ``tf/tfMessage``) as ``T_parent_child``.

    Frame names lose a leading ``/`` (ROS 1 tf allowed it). Raises BadMessage
    if any transform is not finite or has a zero-norm rotation.
    """
    out = []
    try:
        for ts in msg.transforms:
            tr = ts.transform
            out.append(Transform(stamp_of(ts.header), frame_of(ts.header), str(ts.child_frame_id).lstrip("/"),
                                 _finite(_vec(tr.translation), "transform"),
                                 _unit_quaternion(tr.rotation, "transform")))
    except AttributeError as exc:
        raise BadMessage(f"not a TF message ({exc})") from None
    return out


def camera_extrinsic(transforms: Iterable[Transform], body_frame_candidates: Sequence[str],
                     camera_frame: str) -> tuple[FloatArray, str] | None:
    """The camera pose in the body frame, ``T_b_c`` (4x4, metres), chained through /tf_static.

    The transforms form an undirected tree (each edge usable in both
    directions, inverted when walked child-to-parent). A breadth-first search
    from ``camera_frame`` finds the first body frame of ``body_frame_candidates``
    (in that order of preference) that is connected. Returns ``(T_b_c, body_frame)``
    or None when the camera frame is not connected to any candidate.
    """
    # scipy comes with se3: import it only here, so that `pbrmap inspect` starts fast
    from pbrcli.geometry.se3 import invert, make_transform

    edges: dict[str, list[tuple[str, FloatArray]]] = {}
    for tr in transforms:
        T = make_transform(tr.translation, tr.rotation)  # T_parent_child
        edges.setdefault(tr.parent, []).append((tr.child, T))
        edges.setdefault(tr.child, []).append((tr.parent, invert(T)))
    cam = camera_frame.lstrip("/")
    # T_to[f] = T_f_cam: how the camera sits in frame f.
    T_to: dict[str, FloatArray] = {cam: np.eye(4)}
    queue = deque([cam])
    while queue:
        f = queue.popleft()
        for nxt, T_f_n in edges.get(f, []):
            if nxt not in T_to:
                # T_n_cam = T_n_f @ T_f_cam, and T_n_f is the inverse of edge f->n.
                T_to[nxt] = invert(T_f_n) @ T_to[f]
                queue.append(nxt)
    for body in body_frame_candidates:
        b = body.lstrip("/")
        if b in T_to:
            return T_to[b], b
    return None


def to_camera_model(msg: Any) -> CameraModel:
    """Intrinsics from ``sensor_msgs/CameraInfo`` (ROS 1 ``K, D, P`` or ROS 2 ``k, d, p``).

    ``K`` is used; when it is all zeros the left 3x3 of the projection ``P``
    is. Distortion is taken for the plumb-bob and rational-polynomial models
    (OpenCV's coefficient order). Raises BadMessage for a zero or non-finite
    focal length, a zero image size, or another distortion model with non-zero
    coefficients.
    """
    def field(name: str) -> Any:
        v = getattr(msg, name, None)
        return getattr(msg, name.upper()) if v is None else v

    try:
        K = np.asarray(field("k"), dtype=float).reshape(3, 3)
        P = np.asarray(field("p"), dtype=float).reshape(3, 4)
        D = np.asarray(field("d"), dtype=float).ravel()
        width, height = int(msg.width), int(msg.height)
        model = str(getattr(msg, "distortion_model", "")).lower()
    except (AttributeError, ValueError) as exc:
        raise BadMessage(f"not a CameraInfo ({exc})") from None
    if not np.any(K) and np.any(P):
        K = P[:, :3].copy()
    if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0):
        raise BadMessage("camera info: zero or non-finite focal length")
    if width <= 0 or height <= 0:
        raise BadMessage("camera info: zero image size")
    if not np.all(np.isfinite(D)):
        raise BadMessage("camera info: non-finite distortion")
    if np.any(D) and model not in ("plumb_bob", "rational_polynomial", ""):
        raise BadMessage(f"camera info: distortion model {model!r} is not supported")
    if D.size == 0:
        D = np.zeros(5)
    return CameraModel(K=K, width=width, height=height, distortion=D, frame_id=frame_of(msg.header))


def to_gps(msg: Any) -> GpsFix:
    """A GNSS fix from ``sensor_msgs/NavSatFix`` (or ``mavros_msgs/HomePosition``'s ``geo``).

    Latitude and longitude in WGS84 degrees, altitude in metres; ``status`` is
    NavSatStatus.status (-1 = no fix). Raises BadMessage for non-finite or
    out-of-range coordinates.
    """
    try:
        src = msg.geo if hasattr(msg, "geo") else msg
        lat, lon, alt = float(src.latitude), float(src.longitude), float(src.altitude)
        status = int(msg.status.status) if hasattr(msg, "status") else 0
        t = stamp_of(msg.header)
    except AttributeError as exc:
        raise BadMessage(f"not a GPS fix ({exc})") from None
    if not (np.isfinite(lat) and np.isfinite(lon)) or abs(lat) > 90 or abs(lon) > 180:
        raise BadMessage("GPS fix: latitude/longitude not finite or out of range")
    return GpsFix(t, lat, lon, alt if np.isfinite(alt) else float("nan"), status)


def to_range(msg: Any) -> RangeReading:
    """A rangefinder reading from ``sensor_msgs/Range`` (metres; REP 117's infinities kept).

    Raises BadMessage for a NaN range (REP 117: an invalid measurement) or
    limits that are not finite with ``0 <= min_range <= max_range``.
    """
    try:
        r, lo, hi = float(msg.range), float(msg.min_range), float(msg.max_range)
        t = stamp_of(msg.header)
        frame = frame_of(msg.header)
    except AttributeError as exc:
        raise BadMessage(f"not a range reading ({exc})") from None
    if np.isnan(r):
        raise BadMessage("range: NaN (an invalid measurement)")
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 <= lo <= hi):
        raise BadMessage(f"range: limits min_range={lo:g}, max_range={hi:g} are not 0 <= min <= max")
    return RangeReading(t, r, lo, hi, frame)


def to_detections(msg: Any, msgtype: str) -> Detections:
    """Boxes from ``darknet_ros_msgs/BoundingBoxes`` or any ``vision_msgs/Detection2DArray`` layout.

    darknet: corners as given, ``t`` = ``image_header`` stamp when non-zero
    (the image the boxes were found on), else ``header``. vision_msgs: the box
    is centre +- size / 2 (centre ``center.x/y`` before Humble,
    ``center.position.x/y`` from Humble); the score and label are those of the
    best hypothesis (``id``/``score`` or ``hypothesis.class_id/score``).
    Raises BadMessage for NaN or inverted boxes or another type.
    """
    name = type_name(msgtype)
    try:
        if name == "darknet_ros_msgs/BoundingBoxes":
            return _darknet(msg)
        if name == "vision_msgs/Detection2DArray":
            return _vision(msg)
    except AttributeError as exc:
        raise BadMessage(f"{msgtype}: missing field ({exc})") from None
    raise BadMessage(f"{msgtype} is not a detection type pbrmap knows")


def _checked(t: float, boxes: list[list[float]], scores: list[float], labels: list[str],
             frame: str) -> Detections:
    arr = np.asarray(boxes, dtype=float).reshape(-1, 4)
    sc = np.asarray(scores, dtype=float).reshape(-1)
    if not (np.all(np.isfinite(arr)) and np.all(np.isfinite(sc))):
        raise BadMessage("detections: box or score is not finite")
    if np.any(arr[:, 2] < arr[:, 0]) or np.any(arr[:, 3] < arr[:, 1]):
        raise BadMessage("detections: inverted box (xmax < xmin or ymax < ymin)")
    return Detections(t=t, boxes=arr, scores=sc, labels=tuple(labels), frame_id=frame)


def _darknet(msg: Any) -> Detections:
    t_img = stamp_of(msg.image_header) if hasattr(msg, "image_header") else 0.0
    t = t_img if t_img != 0.0 else stamp_of(msg.header)
    bbs = msg.bounding_boxes
    boxes = [[b.xmin, b.ymin, b.xmax, b.ymax] for b in bbs]
    scores = [b.probability for b in bbs]
    labels = [str(getattr(b, "Class", getattr(b, "class_", ""))) for b in bbs]
    frame = frame_of(msg.image_header) if hasattr(msg, "image_header") else frame_of(msg.header)
    return _checked(t, boxes, scores, labels, frame or frame_of(msg.header))


def _hypothesis(results: Any) -> tuple[float, str]:
    best_score, best_label = 0.0, ""
    for i, r in enumerate(results):
        h = getattr(r, "hypothesis", r)
        score = float(h.score)
        label = getattr(h, "class_id", None)
        if label is None:
            label = getattr(h, "id", "")
        if i == 0 or score > best_score:
            best_score, best_label = score, str(label)
    return best_score, best_label


def _vision(msg: Any) -> Detections:
    t = stamp_of(msg.header)
    dets = msg.detections
    if t == 0.0 and len(dets):
        t = stamp_of(dets[0].header)
    boxes, scores, labels = [], [], []
    for d in dets:
        c = d.bbox.center
        pos = getattr(c, "position", c)
        cx, cy = float(pos.x), float(pos.y)
        hw, hh = float(d.bbox.size_x) / 2.0, float(d.bbox.size_y) / 2.0
        boxes.append([cx - hw, cy - hh, cx + hw, cy + hh])
        s, lab = _hypothesis(d.results)
        scores.append(s)
        labels.append(lab)
    return _checked(t, boxes, scores, labels, frame_of(msg.header))
