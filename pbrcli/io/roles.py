"""Topic roles: which topic of a log is the vehicle pose, the camera, the detections...

:func:`find_roles` ranks the candidate topics of each role by message type
and name (rules below and in docs/logs.md) and says, for each role, what
was chosen, why, and which alternatives lost. ``--topic ROLE=NAME``
overrides reach it as ``overrides``. :func:`capabilities` turns the roles into
the sentences ``pbrmap inspect`` prints about what replay can do.

Rules (higher rank wins; ties go to the topic with more messages, then name):

- pose: PoseStamped > Odometry > PoseWithCovarianceStamped;
  ``/mavros/local_position/pose`` first, other ``local_position`` topics next;
  set-points, goals and targets last (they are commands, not the vehicle).
- color / depth: ``sensor_msgs/Image`` or ``CompressedImage``; "depth" in the
  name makes a depth topic, otherwise a colour one; raw is preferred to
  compressed (no decoding), "aligned_depth_to_color" for depth, "color"/"rgb"
  for colour; infrared and disparity images are not colour.
- camera_info: the CameraInfo whose namespace is the colour topic's; never
  a depth camera's when another exists.
- detections: ``darknet_ros_msgs/BoundingBoxes`` or
  ``vision_msgs/Detection2DArray`` only (other detection types are unknown
  layouts and are not taken).
- gps: NavSatFix; ``/mavros/global_position/global`` first, "raw" fixes last.
- tf_static: a TFMessage topic whose name ends in ``tf_static``.
- tf: the dynamic transforms, a TFMessage topic named ``/tf`` (any
  namespace), else another TFMessage topic not named ``tf_static``; a
  gimbal's changing camera mount comes from it (docs/logs.md).
- rangefinder: ``sensor_msgs/Range``; a MAVROS ``distance_sensor`` topic or
  a name with "down", "rangefinder", "lidar" or "altimeter" first; a
  sideways or upward sensor named so ("up", "front", "left", ...) is not
  taken. It gives the ground under the UAV (docs/planning.md, base circle).

A topic whose type has no definition cannot be decoded and is never chosen.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping
from dataclasses import fields

from pbrcli.data import TopicRoles
from pbrcli.errors import UsageError
from pbrcli.io.logs_base import TopicInfo

ROLES: tuple[str, ...] = tuple(f.name for f in fields(TopicRoles) if f.name != "reasons")

POSE_TYPES = ("geometry_msgs/PoseStamped", "nav_msgs/Odometry", "geometry_msgs/PoseWithCovarianceStamped")
IMAGE_TYPES = ("sensor_msgs/Image", "sensor_msgs/CompressedImage")
DETECTION_TYPES = ("darknet_ros_msgs/BoundingBoxes", "vision_msgs/Detection2DArray")
ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "pose": POSE_TYPES, "camera_info": ("sensor_msgs/CameraInfo",), "color": IMAGE_TYPES,
    "depth": IMAGE_TYPES, "detections": DETECTION_TYPES, "gps": ("sensor_msgs/NavSatFix",),
    "tf_static": ("tf2_msgs/TFMessage", "tf/tfMessage"),
    "tf": ("tf2_msgs/TFMessage", "tf/tfMessage"),
    "rangefinder": ("sensor_msgs/Range",),
}


def _short(msgtype: str) -> str:
    parts = msgtype.split("/")
    return f"{parts[0]}/{parts[-1]}" if len(parts) >= 2 else msgtype


def _is_depth(name: str) -> bool:
    return "depth" in name.lower()


def _pose_rank(t: TopicInfo) -> tuple[int, str]:
    n = t.name.lower()
    typ = _short(t.msgtype)
    if any(w in n for w in ("setpoint", "goal", "target", "cmd")):
        return 0, "a set-point/goal topic (a command, not the vehicle)"
    if t.name.rstrip("/") == "/mavros/local_position/pose":
        return 100, "the MAVROS local position (the method's pose source)"
    if "local_position" in n:
        return 80, f"a MAVROS local_position topic ({typ})"
    return {"geometry_msgs/PoseStamped": 50, "nav_msgs/Odometry": 40}.get(typ, 30), f"a {typ} stream"


def _color_rank(t: TopicInfo) -> tuple[int, str]:
    n = t.name.lower()
    if _is_depth(n):
        return -1, "a depth image"
    if any(w in n for w in ("infra", "/ir/", "disparity", "thermal")):
        return 1, "an infrared/disparity image"
    raw = _short(t.msgtype) == "sensor_msgs/Image"
    score = (20 if raw else 10) + (5 if any(w in n for w in ("color", "colour", "rgb")) else 0)
    return score, ("raw" if raw else "compressed") + " colour image"


def _depth_rank(t: TopicInfo) -> tuple[int, str]:
    n = t.name.lower()
    if not _is_depth(n):
        return -1, "not a depth image"
    raw = _short(t.msgtype) == "sensor_msgs/Image"
    score = (20 if raw else 10) + (5 if "aligned_depth_to_color" in n else 0)
    return score, ("raw" if raw else "compressed") + " depth image" + (
        " aligned to colour" if "aligned_depth_to_color" in n else "")


def _gps_rank(t: TopicInfo) -> tuple[int, str]:
    n = t.name.lower()
    if "global_position/global" in n:
        return 100, "the MAVROS global position fix"
    if "raw" in n:
        return 10, "a raw fix"
    return 50, "a NavSatFix stream"


def _tf_rank(t: TopicInfo) -> tuple[int, str]:
    if t.name.rstrip("/").endswith("tf_static"):
        return 100, "the static transforms"
    return -1, "dynamic transforms"


def _tf_dynamic_rank(t: TopicInfo) -> tuple[int, str]:
    name = t.name.rstrip("/")
    if name.endswith("tf_static"):
        return -1, "static transforms"
    if name == "/tf" or name.endswith("/tf"):
        return 100, "the dynamic transforms"
    return 10, "a transform stream"


_NOT_DOWN = frozenset(("up", "upward", "top", "front", "forward", "rear", "back", "left", "right", "side"))


def _rangefinder_rank(t: TopicInfo) -> tuple[int, str]:
    words = set(re.split(r"[/_\-.]+", t.name.lower()))
    if words & _NOT_DOWN and "down" not in words:
        return -1, "a range sensor that does not look down"
    n = t.name.lower()
    if "distance_sensor" in n or any(w in n for w in ("down", "rangefinder", "lidar", "altimeter")):
        return 100, "a downward rangefinder"
    return 50, "a range sensor"


def _plain_rank(what: str) -> Callable[[TopicInfo], tuple[int, str]]:
    return lambda t: (50, what)


def _choose(role: str, topics: Mapping[str, TopicInfo], rank: Callable[[TopicInfo], tuple[int, str]],
            ) -> tuple[str | None, str]:
    allowed = ROLE_TYPES[role]
    cands = [t for t in topics.values() if _short(t.msgtype) in allowed]
    undecodable = [t.name for t in cands if not t.definition_available]
    scored = [(rank(t), t) for t in cands if t.definition_available]
    scored = [(r, t) for r, t in scored if r[0] >= 0]
    if not scored:
        why = f"no topic of type {' or '.join(allowed)}"
        if undecodable:
            why += f" with a definition ({', '.join(undecodable)} cannot be decoded)"
        return None, why
    scored.sort(key=lambda rt: (-rt[0][0], -rt[1].count, rt[1].name))
    (_, why), best = scored[0]
    text = f"{best.name}: {why}, {best.count} msgs"
    if len(scored) > 1:
        text += "; over " + ", ".join(f"{t.name} ({r[1]}, {t.count} msgs)" for r, t in scored[1:4])
        if len(scored) > 4:
            text += f" and {len(scored) - 4} more"
    return best.name, text


_TRANSPORTS = ("compressed", "compresseddepth", "theora", "zstd")


def _namespace(name: str) -> str:
    """The camera namespace of a topic: ``/cam/rgb/image_raw/compressed`` -> ``/cam/rgb``."""
    parts = name.rstrip("/").split("/")
    if parts and parts[-1].lower() in _TRANSPORTS:  # image_transport adds the transport as a last level
        parts = parts[:-1]
    return "/".join(parts[:-1])


def _camera_info(topics: Mapping[str, TopicInfo], color: str | None, depth: str | None) -> tuple[str | None, str]:
    def rank(t: TopicInfo) -> tuple[int, str]:
        if color and _namespace(t.name) == _namespace(color):
            return 100, f"beside the colour topic {color}"
        common = len(os.path.commonprefix([t.name, color or ""]))
        if _is_depth(t.name):
            return 5, "a depth camera's info"
        return 10 + min(common, 80), "camera info"

    return _choose("camera_info", topics, rank)


def find_roles(topics: Mapping[str, TopicInfo], overrides: Mapping[str, str] | None = None) -> TopicRoles:
    """Choose the topic of each role (see the module notes); ``overrides`` maps role -> topic.

    Raises :class:`~pbrcli.errors.UsageError` for an unknown role, a topic that
    is not in the log, or a topic whose type cannot play the role.
    """
    overrides = dict(overrides or {})
    for role, topic in overrides.items():
        if role not in ROLES:
            raise UsageError(f"--topic {role}={topic}: unknown role {role!r} (roles: {', '.join(ROLES)})")
        if topic not in topics:
            raise UsageError(f"--topic {role}={topic}: the log has no topic {topic}")
        if _short(topics[topic].msgtype) not in ROLE_TYPES[role]:
            raise UsageError(f"--topic {role}={topic}: {topics[topic].msgtype} cannot be the {role} "
                             f"(expected {' or '.join(ROLE_TYPES[role])})")
    chosen: dict[str, str | None] = {}
    reasons: dict[str, str] = {}
    ranks: dict[str, Callable[[TopicInfo], tuple[int, str]]] = {
        "pose": _pose_rank, "color": _color_rank, "depth": _depth_rank,
        "detections": _plain_rank("a detection type pbrmap reads"), "gps": _gps_rank, "tf_static": _tf_rank,
        "tf": _tf_dynamic_rank, "rangefinder": _rangefinder_rank,
    }
    for role in ROLES:
        if role in overrides:
            chosen[role], reasons[role] = overrides[role], f"{overrides[role]}: set by --topic"
        elif role != "camera_info":
            chosen[role], reasons[role] = _choose(role, topics, ranks[role])
    if "camera_info" not in overrides:
        chosen["camera_info"], reasons["camera_info"] = _camera_info(topics, chosen["color"], chosen["depth"])
    return TopicRoles(**{r: chosen[r] for r in ROLES}, reasons=reasons)


def capabilities(roles: TopicRoles) -> list[str]:
    """What replay and the later commands can do with a log of these roles, one sentence each."""
    out = []
    if roles.pose is None:
        out.append("no poses: replay cannot run (it needs the vehicle pose; try --topic pose=NAME)")
    if roles.detections is None:
        out.append("no detection topic: replay needs --detector MODEL.onnx" if roles.color
                   else "no detection topic and no images: replay cannot find targets")
    if roles.color is None:
        out.append("no colour images: no detector run, no SfM reconstruction, no images in the recording")
    if roles.camera_info is None:
        out.append("no camera info: intrinsics come from the configuration (camera.width, height, hfov_deg)")
    if roles.depth is None:
        out.append("no depth: reconstruct will use --method sfm" if roles.color
                   else "no depth and no images: reconstruct cannot run")
    if roles.tf_static is None:
        out.append("no /tf_static: the camera mount comes from the configuration (camera.extrinsic_*)")
    if roles.gps is None:
        out.append("no GPS fix: results stay in local ENU metres (no georeferencing)")
    if roles.pose is not None and (roles.detections is not None or roles.color is not None):
        out.insert(0, "replay can run" + (" from the logged detections" if roles.detections else " with a detector"))
    return out
