"""Replay a flight log into a RUN folder: the reading side of ``pbrmap replay``.

:func:`replay_log` opens the log, finds the topic roles, reads the camera
intrinsics (the first valid CameraInfo), the camera mount (``/tf`` for a
gimbal, ``/tf_static``, or the configuration: :func:`mount_of`) and the GPS origin in short pre-passes that stop early, then
streams the pose and detection topics once, in log-time order (images only
with ``images=True``: replay from logged detections decodes no pixels),
through :class:`~pbrcli.pipeline.replay.Replay`, and writes the RUN folder
(docs/run-folder.md) through :class:`~pbrcli.pipeline.run_folder.RunWriter`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pbrcli import __version__
from pbrcli.config import Config
from pbrcli.data import TopicRoles
from pbrcli.errors import BadMessage, MissingRoleError
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.mount import MountTrack
from pbrcli.geometry.se3 import make_transform
from pbrcli.io.digest import log_digest
from pbrcli.pipeline.replay import Recorder, Replay, b_cylinder_record, build_replay, target_records
from pbrcli.pipeline.run_folder import RunWriter
from pbrcli.pipeline.summary import summary_dict

#: Body frame names tried, in order, when chaining /tf_static to the camera.
BODY_FRAMES = ("base_link", "base_link_frd", "body", "fcu", "base_footprint", "uav1/base_link")

#: At most this many CameraInfo / tf_static / GPS messages are read by the pre-passes.
PREPASS_LIMIT = 200

FloatArray = np.ndarray


@dataclass(frozen=True)
class ReplayResult:
    """What :func:`replay_log` made: the RUN folder, its run.json and target records."""

    run_dir: Path
    info: dict[str, Any]
    targets: list[dict[str, Any]]
    elapsed_s: float


def _first_camera(reader: Any, topic: str | None, cfg: Config) -> tuple[CameraModel, str, int]:
    """(camera, source, invalid CameraInfo count): the first valid CameraInfo, else the configured camera."""
    from pbrcli.io.messages import to_camera_model

    bad = 0
    if topic is not None:
        for n, msg in enumerate(reader.messages([topic])):
            if n >= PREPASS_LIMIT:
                break
            try:
                return to_camera_model(msg.decode()), "camera_info", bad
            except BadMessage:
                bad += 1
    c = cfg.camera
    return CameraModel.from_fov(c.width, c.height, c.hfov_deg), "config", bad


def mount_of(reader: Any, roles: TopicRoles, camera_frame: str, cfg: Config) -> tuple[MountTrack, str, str]:
    """(T_b_c track, source, note): the camera mount from ``/tf`` + ``/tf_static``, else the configuration.

    Source "tf" when a transform on the camera's chain to a body frame
    changes on ``/tf`` (a gimbal: interpolated in time, see
    :class:`~pbrcli.geometry.mount.MountTrack`), "tf_static" when the chain
    is all static, "config" otherwise (with a one-line note why). The
    reconstruction workers call this too, on the same log.
    """
    from pbrcli.io.tf import read_mount

    note = ""
    if roles.tf_static is not None or roles.tf is not None:
        found = read_mount(reader, roles.tf_static, roles.tf, camera_frame, BODY_FRAMES)
        if found.track is not None and found.source is not None:
            return found.track, found.source, ""
        note = f"{found.note}; configured extrinsic used"
    c = cfg.camera
    return MountTrack.constant(make_transform(c.extrinsic_translation, c.extrinsic_quaternion)), "config", note


def _gps_origin(reader: Any, topic: str | None) -> dict[str, float] | None:
    from pbrcli.io.messages import to_gps

    if topic is None:
        return None
    for n, msg in enumerate(reader.messages([topic])):
        if n >= PREPASS_LIMIT:
            break
        try:
            fix = to_gps(msg.decode())
        except BadMessage:
            continue
        if fix.status >= 0:
            return {"latitude": fix.latitude, "longitude": fix.longitude, "altitude": fix.altitude}
    return None


def _detection_rate(reader: Any, topic: str) -> float:
    """The detector's rate (Hz): 1 / the median interval of the first detection messages' log times.

    The topic's mean rate over the whole log would underestimate a detector
    that ran only part of the flight; no message is decoded for this.
    """
    times = []
    for n, msg in enumerate(reader.messages([topic])):
        if n >= PREPASS_LIMIT:
            break
        times.append(msg.log_time)
    dt = np.diff(np.asarray(times))
    dt = dt[dt > 0]
    if len(dt):
        return float(1.0 / np.median(dt))
    return float(reader.topics[topic].rate_hz)


def _roles_dict(roles: TopicRoles) -> dict[str, str | None]:
    return {k: getattr(roles, k) for k in ("pose", "camera_info", "color", "depth", "detections", "gps", "tf_static",
                                                "tf", "rangefinder")}


def _camera_dict(cam: CameraModel) -> dict[str, Any]:
    return {"K": np.asarray(cam.K).tolist(), "distortion": np.asarray(cam.distortion).tolist(),
            "width": cam.width, "height": cam.height, "frame_id": cam.frame_id}


def replay_log(paths: Sequence[str | Path], run_dir: str | Path, cfg: Config,
               role_overrides: Mapping[str, str] | None = None, images: bool = False,
               record: bool = True, progress: Callable[[float, float], None] | None = None,
               detector: Any = None) -> ReplayResult:
    """Replay the log at ``paths`` into the RUN folder ``run_dir``.

    Raises :class:`~pbrcli.errors.MissingRoleError` when the log has no pose
    topic or no detections topic (nothing usable), :class:`~pbrcli.errors.LogError`
    for an unreadable log. Everything else that is wrong (bad messages,
    frames without a pose, bad boxes, images of the wrong size) is counted,
    written to events.jsonl and summarised, and the replay goes on.
    ``progress(seconds_done, seconds_total)`` (s of log time) is called as the stream advances.

    With a ``detector`` (an object with ``step(Image) -> Detections``, e.g.
    :class:`~pbrcli.perception.detector.OnnxDetector`) the boxes come from
    running it on the log's colour images, stamped with each image's stamp,
    and the detections topic is not read.
    """
    from pbrcli.io.logs import open_log
    from pbrcli.io.messages import to_detections, to_image, to_pose
    from pbrcli.io.roles import find_roles

    wall0 = time.perf_counter()
    with open_log([Path(p) for p in paths]) as reader:
        roles = find_roles(reader.topics, dict(role_overrides or {}))
        if roles.pose is None:
            raise MissingRoleError("nothing usable: the log has no vehicle pose topic "
                                   "(geometry_msgs/PoseStamped, e.g. /mavros/local_position/pose); "
                                   "name one with --topic pose=NAME", reader.path)
        if detector is not None and roles.color is None:
            raise MissingRoleError("nothing usable for --detector: the log has no colour image topic "
                                   "(sensor_msgs/Image or CompressedImage); name one with --topic color=NAME",
                                   reader.path)
        if detector is None and roles.detections is None:
            raise MissingRoleError("nothing usable: the log has no detections topic "
                                   "(darknet_ros_msgs/BoundingBoxes or vision_msgs/Detection2DArray); "
                                   "name one with --topic detections=NAME", reader.path)
        camera, camera_source, bad_infos = _first_camera(reader, roles.camera_info, cfg)
        cam_frame = camera.frame_id
        mount, T_source, T_note = mount_of(reader, roles, cam_frame, cfg)
        T_b_c = mount.static
        gps = _gps_origin(reader, roles.gps)
        det_topic = roles.color if detector is not None else roles.detections
        assert det_topic is not None
        det_rate = _detection_rate(reader, det_topic)
        run_id = log_digest(reader.paths)

        with RunWriter(run_dir) as writer:
            writer.write_config(cfg)
            recorders: list[Recorder] = []
            if record:
                from pbrcli.viz.rerun_recorder import RerunRecorder

                recorders.append(RerunRecorder(writer.path / "recording.rrd", start=reader.start,
                                               recording_id=f"{run_id}:{cfg.seed}", b_cylinder_of=b_cylinder_record))
            # a deregistered target's points are saved at once and dropped from memory (see Replay)
            saved_points: dict[int, str] = {}

            def save_points(tg: Any) -> None:
                saved_points[tg.id] = writer.write_points(tg.id, tg.points)

            try:
                replay = build_replay(cfg, camera, T_b_c, det_rate, writer.events, recorders,
                                      pose_sink=writer.poses.add, plan_sink=writer.write_plan,
                                      on_deregistered=save_points)
                replay.frames.set_mount(mount)
                t0 = reader.start
                if bad_infos:
                    for _ in range(bad_infos):
                        replay.bad_message("camera_info", "camera info: zero or non-finite focal length "
                                           "(or another unusable CameraInfo)", t0, advance=False)
                if camera_source == "config":
                    replay.warn("no valid CameraInfo: intrinsics from the configuration "
                                f"({camera.width}x{camera.height}, hfov {cfg.camera.hfov_deg} deg)", t0)
                if T_note:
                    replay.warn(T_note, t0)
                _stream(reader, roles, replay, images, progress, to_pose, to_detections, to_image, detector)
                # what the reader found wrong with the log itself (truncation, index mismatch...)
                for text in dict.fromkeys(reader.warnings):
                    replay.warn(f"log: {text}", replay.last_time if replay.last_time is not None else reader.end)
                counts = replay.finish()
            except BaseException:
                for r in recorders:
                    abort = getattr(r, "abort", None)
                    if abort is not None:
                        abort()
                raise
            targets = target_records(
                replay, lambda tg: saved_points.get(tg.id) or writer.write_points(tg.id, tg.points))
            info: dict[str, Any] = {
                "pbrmap_version": __version__,
                "log": {"paths": [str(Path(p).resolve()) for p in reader.paths], "sha256": run_id,
                        "storage": reader.storage},
                "roles": _roles_dict(roles),
                "camera": _camera_dict(camera), "camera_source": camera_source,
                "T_b_c": np.asarray(T_b_c).tolist(), "T_b_c_source": T_source,
                "mount": _mount_info(mount, T_source, replay.frames.mount.held),
                "gps_origin": gps, "ground_z": replay.ground_z,
                "start": reader.start, "end": reader.end, "seed": cfg.seed,
                "sort": dict(zip(("min_hits", "max_age"), _sort_frames(cfg, det_rate), strict=True)),
                "detection_rate_hz": det_rate,
                "detector": None if detector is None else str(getattr(detector, "path", type(detector).__name__)),
                "motion": _motion_info(replay),
                "summary": summary_dict(counts, targets, reader.duration),
            }
            writer.finish(info, targets)
    return ReplayResult(Path(run_dir), info, targets, time.perf_counter() - wall0)


def _mount_info(mount: MountTrack, source: str, held: int) -> dict[str, Any]:
    """run.json's ``mount``: where the mount came from and, for a gimbal, its span and depression range."""
    out: dict[str, Any] = {"source": source, "dynamic": source == "tf"}
    if source == "tf":
        dep = np.degrees(mount.depression(mount.stamps))
        out.update(stamps=int(len(mount.stamps)), start=float(mount.stamps[0]), end=float(mount.stamps[-1]),
                   depression_deg=[round(float(dep.min()), 3), round(float(dep.max()), 3)],
                   frames_held=int(held))
    return out


def _motion_info(replay: Replay) -> dict[str, Any] | None:
    """The supervisor's final state and its decisions' count, for run.json."""
    if replay.motion is None:
        return None
    sup = replay.motion.supervisor
    return {"state": str(getattr(sup.state, "value", sup.state)), "current_target": sup.current_target,
            "decisions": len(replay.motion.decisions), "dropped": sorted(int(i) for i in sup.dropped),
            "mapped": sorted(int(i) for i in sup.mapped)}


def _sort_frames(cfg: Config, rate: float) -> tuple[int, int]:
    from pbrcli.pipeline.replay import sort_frames

    return sort_frames(cfg, rate)


def _stream(reader: Any, roles: TopicRoles, replay: Replay, images: bool,
            progress: Callable[[float, float], None] | None,
            to_pose: Callable[..., Any], to_detections: Callable[..., Any], to_image: Callable[..., Any],
            detector: Any = None) -> None:
    """The one pass over the log: poses, detections (or colour images for the detector, or to record), ranges."""
    from pbrcli.io.messages import to_range

    pose_t = roles.pose
    det_t = None if detector is not None else roles.detections
    img_t = roles.color if (images or detector is not None) else None
    range_t = roles.rangefinder
    topics = [t for t in (pose_t, det_t, img_t, range_t) if t is not None]
    last_progress = -np.inf
    for msg in reader.messages(topics):
        lt = msg.log_time
        topic = msg.topic
        try:
            decoded = msg.decode()
            if topic == pose_t:
                replay.pose(to_pose(decoded, msg.msgtype), lt)
            elif topic == det_t:
                replay.detections(to_detections(decoded, msg.msgtype), lt)
            elif topic == range_t:
                replay.rangefinder(to_range(decoded), lt)
            elif topic == img_t:
                image = to_image(decoded, msg.msgtype)
                if replay.image(image, lt) and detector is not None:
                    replay.detections(detector.step(image), lt)
            else:
                replay.other(lt)
        except BadMessage as exc:
            role = ("pose" if topic == pose_t else "detections" if topic == det_t
                    else "rangefinder" if topic == range_t else "color")
            replay.bad_message(role, exc.message, lt)
        if progress is not None and lt - last_progress >= 1.0:
            progress(lt - reader.start, reader.duration)
            last_progress = lt
    if progress is not None:
        progress(reader.duration, reader.duration)
