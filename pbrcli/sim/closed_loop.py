"""``pbrmap simulate --closed-loop``: the replay pipeline flies the simulated UAV.

One pipeline. The closed loop builds the very :class:`~pbrcli.pipeline.replay.Replay`
that ``pbrmap replay`` builds (:func:`~pbrcli.pipeline.replay.build_replay`:
SORT, the points tracker with the seeded generator, the motion supervisor
deciding phase ends from the logged positions) and feeds it, message by
message, exactly what ``pbrmap replay`` will read back from the log: every
pose and detection message is serialized for the log, deserialized again and
converted by the same :mod:`pbrcli.io.messages` functions, at the log time
the log stores (integer nanoseconds). The camera model, the extrinsic and
the detection rate the Replay is built with are derived the way
:func:`~pbrcli.pipeline.source.replay_log` derives them from the log (the
CameraInfo and /tf_static messages round-tripped, the median interval of the
first detection messages' log times). Replaying the recorded log therefore
repeats every decision, at the same log time, bit for bit.

The UAV flies what the supervisor decides (:class:`~pbrcli.sim.closed_loop_flight.DecisionFlight`).
Its flight controller tracks the setpoint with its *estimate*: the logged
pose is the setpoint plus the estimator's jitter, and the true UAV (which the
camera renders from) is off by the estimator's smooth random walk:
``p_true = p_set - e_walk``, ``p_logged = p_set + e_jitter``.

Detection messages are logged ``DETECTION_LATENCY`` after the image they were
found on (their stamp is the image's), as a real detector's are, and
rangefinder readings ``RANGE_LATENCY`` after their stamp: no detection or
reading shares a log time with a pose, so no reader's tie order can change
what replay sees. The downward rangefinder (``[rangefinder]``, a
``sensor_msgs/Range``) measures from the true UAV along its body's -z axis
to the scene (terrain, rocks, pedestals, distractors), with Gaussian noise;
no return is ``+inf`` (REP 117).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.config import Config
from pbrcli.data import Detections, GpsFix, Image, PoseStamped, RangeReading, Transform
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.geo import enu_to_geodetic
from pbrcli.geometry.mount import gimbal_mount
from pbrcli.geometry.se3 import make_transform
from pbrcli.io.atomic import atomic_open
from pbrcli.io.tf import MountStream
from pbrcli.io.writer import LogWriter
from pbrcli.motion.ground import body_down
from pbrcli.pipeline.replay import ListSink, Replay, build_replay
from pbrcli.pipeline.source import BODY_FRAMES
from pbrcli.planning.lawnmower import footprint_depth
from pbrcli.planning.plans import plan_survey
from pbrcli.sim.closed_loop_flight import DecisionFlight
from pbrcli.sim.closed_loop_truth import write_closed_loop_truth
from pbrcli.sim.detector import boxes_from_hits, score_detections
from pbrcli.sim.detector_per_pbr import PerPbrDetectorModel
from pbrcli.sim.flight import ESTIMATION, MAPPING
from pbrcli.sim.outputs import default_truth_path, whole_outputs
from pbrcli.sim.render import RgbdRenderer
from pbrcli.sim.scenario import Scenario
from pbrcli.sim.survey import (
    REST_AFTER,
    ROS1_TOPICS,
    ROS2_TOPICS,
    T0,
    Topics,
    _period,
    gimbal_transforms,
    pose_errors,
    sim_camera,
    yaw_quaternions,
)
from pbrcli.sim.truth import world_truth
from pbrcli.sim.world import build_world

FloatArray = NDArray[np.float64]

DETECTION_LATENCY = 0.01  # s from an image's stamp to its detection message's log time
RANGE_LATENCY = 0.005  # s from a rangefinder reading's stamp to its log time (between a pose and a detection)
MAX_FLIGHT_S = 3600.0  # s: the log of a flight still airborne then ends there (a runaway guard)


@dataclass(frozen=True)
class ClosedLoopResult:
    """What a closed-loop simulation wrote and measured.

    ``decisions`` are the motion events (events.jsonl's ``motion`` lines)
    the live pipeline took, also written to ``decisions_path``; ``mapped``
    the target ids whose mapping ended; ``events`` every event of the live run.
    """

    log: Path
    truth: Path
    decisions_path: Path
    duration: float
    counts: dict[str, int]
    precision: float
    recall: float
    decisions: list[dict[str, Any]]
    mapped: list[int]
    events: list[dict[str, Any]]
    elapsed_s: float


class _TapWriter(LogWriter):
    """A LogWriter that also hands the pose and detection messages, as a reader will decode them, to a callback."""

    def __init__(self, path: Path, fmt: str, tapped: dict[str, str],
                 feed: Callable[[str, str, float, Any], None]) -> None:
        super().__init__(path, fmt)
        self._tapped = tapped  # topic -> role
        self._feed = feed

    def write(self, topic: str, msgtype: str, t: float, msg: Any) -> None:
        """Write as LogWriter does; a tapped topic's message is decoded back and fed at its stored log time."""
        role = self._tapped.get(topic)
        if role == "detections":
            t = t + DETECTION_LATENCY
        elif role == "rangefinder":
            t = t + RANGE_LATENCY
        super().write(topic, msgtype, t, msg)
        if role is not None:
            self._feed(role, msgtype, int(round(t * 1e9)) / 1e9, roundtrip(self, msg, msgtype))


def roundtrip(writer: LogWriter, msg: Any, msgtype: str) -> Any:
    """``msg`` serialized as the log stores it and deserialized again (what a reader's ``decode`` returns)."""
    from pbrcli.io.writer import _full

    ts, mt = writer.typestore, _full(msgtype)
    if writer.ros1:
        return ts.deserialize_ros1(ts.serialize_ros1(msg, mt), mt)
    return ts.deserialize_cdr(ts.serialize_cdr(msg, mt), mt)


def replay_inputs(writer: LogWriter, topics: Topics, camera: CameraModel, cfg: Config,
                  detection_times: FloatArray) -> tuple[CameraModel, FloatArray, float]:
    """(camera, T_b_c, detection rate Hz) as :func:`~pbrcli.pipeline.source.replay_log` will find them in the log.

    The CameraInfo and /tf_static messages are round-tripped and converted
    by the replay's functions; the rate is ``1 / median(diff)`` of the first
    200 detection log times (ns-rounded), as the replay's pre-pass measures it.
    """
    from pbrcli.io.messages import camera_extrinsic, to_camera_model, to_transforms
    from pbrcli.pipeline.source import BODY_FRAMES, PREPASS_LIMIT

    info = writer.new("sensor_msgs/msg/CameraInfo", header=writer.header(T0, camera.frame_id),
                      height=camera.height, width=camera.width, distortion_model="plumb_bob",
                      d=np.asarray(camera.distortion, dtype=np.float64).ravel(),
                      k=np.asarray(camera.K, dtype=np.float64).ravel(), r=np.eye(3).ravel(),
                      p=np.hstack([np.asarray(camera.K, dtype=np.float64), np.zeros((3, 1))]).ravel())
    cam = to_camera_model(roundtrip(writer, info, "sensor_msgs/msg/CameraInfo"))
    tr = _mount(cfg, topics)
    tf = writer.new("tf2_msgs/msg/TFMessage", transforms=[writer.new(
        "geometry_msgs/msg/TransformStamped", header=writer.header(tr.t, tr.parent), child_frame_id=tr.child,
        transform=writer.new("geometry_msgs/msg/Transform",
                             translation=writer.new("geometry_msgs/msg/Vector3", x=tr.translation[0],
                                                    y=tr.translation[1], z=tr.translation[2]),
                             rotation=writer.new("geometry_msgs/msg/Quaternion", x=tr.rotation[0], y=tr.rotation[1],
                                                 z=tr.rotation[2], w=tr.rotation[3])))])
    found = camera_extrinsic(to_transforms(roundtrip(writer, tf, "tf2_msgs/msg/TFMessage")), BODY_FRAMES,
                             cam.frame_id)
    assert found is not None
    ns = np.round((detection_times[:PREPASS_LIMIT] + DETECTION_LATENCY) * 1e9).astype(np.int64)
    dt = np.diff(ns / 1e9)
    dt = dt[dt > 0]
    return cam, found[0], float(1.0 / np.median(dt))


def _mount(cfg: Config, topics: Topics) -> Transform:
    return Transform(T0, "base_link", topics.camera_frame, np.asarray(cfg.camera.extrinsic_translation, dtype=float),
                     np.asarray(cfg.camera.extrinsic_quaternion, dtype=float))


def rangefinder_reading(renderer: RgbdRenderer, p_true: FloatArray, q_true: FloatArray, t: float,
                        spec: dict[str, Any], rng: np.random.Generator) -> RangeReading:
    """What the downward rangefinder reads at the true pose: distance to the scene along the body's -z axis.

    Gaussian noise of ``spec["noise"]`` m; beyond ``max_range`` (or nothing
    hit) ``+inf``, nearer than ``min_range`` ``-inf`` (REP 117).
    """
    r = renderer.distance(p_true, body_down(q_true)) + float(rng.normal(0.0, spec["noise"]))
    lo, hi = float(spec["min_range"]), float(spec["max_range"])
    r = math.inf if not r <= hi else -math.inf if r < lo else r
    return RangeReading(t, r, lo, hi, "rangefinder")


def _feeder(replay_box: list[Replay], mount: MountStream | None = None) -> Callable[[str, str, float, Any], None]:
    from pbrcli.errors import BadMessage
    from pbrcli.io.messages import to_detections, to_pose, to_range, to_transforms

    def feed(role: str, msgtype: str, log_time: float, decoded: Any) -> None:
        replay = replay_box[0]
        try:
            if role == "tf":  # the gimbal, as a later replay reads it from /tf
                if mount is not None:
                    mount.add(to_transforms(decoded), log_time)
            elif role == "pose":
                replay.pose(to_pose(decoded, msgtype), log_time)
            elif role == "rangefinder":
                replay.rangefinder(to_range(decoded), log_time)
            else:
                replay.detections(to_detections(decoded, msgtype), log_time)
        except BadMessage as exc:
            replay.bad_message(role, exc.message, log_time)

    return feed


def run_closed_loop(sc: Scenario, cfg: Config, log_path: str | Path, truth_path: str | Path, fmt: str = "ros1",
                    precision: float | None = None, recall: float | None = None,
                    progress: Callable[[float, float], None] | None = None,
                    max_flight_s: float = MAX_FLIGHT_S) -> ClosedLoopResult:
    """Fly scenario ``sc`` closed-loop and write the log, its truth and ``<log>.decisions.jsonl``.

    The pose tick is ``1 / rate_hz`` of the scenario's pose stream; per tick:
    the setpoint, the logged pose (fed to the pipeline), the GPS fix, a
    colour + depth frame (camera rate in estimation and mapping, survey rate
    otherwise) and detections at their rates, then every new motion decision
    is flown. Ends ``REST_AFTER`` s after landing (or at ``max_flight_s``).
    ``progress(flight s, expected s)`` is called as it goes. A flight still
    airborne at ``max_flight_s`` (a runaway guard) ends the log there, noted
    in the truth file's ``closed_loop.landed``. The detector model keeps one
    recall credit per PBR (:class:`~pbrcli.sim.detector_per_pbr.PerPbrDetectorModel`),
    so that no rock is starved of hits while others are in view.
    """
    wall0 = time.perf_counter()
    log_path, truth_path = Path(log_path), Path(truth_path)
    world = build_world(sc)
    truth = world_truth(world)
    topics = ROS1_TOPICS if fmt == "ros1" else ROS2_TOPICS
    camera = sim_camera(sc, cfg)
    camera = CameraModel(K=camera.K, width=camera.width, height=camera.height, frame_id=topics.camera_frame)
    cam, det_cfg, pose_cfg, fl, rf = (sc.sections[k] for k in ("camera", "detector", "pose", "flight", "rangefinder"))
    R = float(pose_cfg["rate_hz"])
    area = sc.sections["area"]
    (x0, y0), (x1, y1) = area["min"], area["max"]
    region = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)
    altitude = float(fl["altitude"]) if fl["altitude"] is not None else cfg.motion.search_altitude
    survey = plan_survey(region, altitude, cfg.motion, camera, math.radians(cfg.camera.depression_deg),
                         fl["line_spacing"])
    rewind = cfg.motion.resume_rewind * footprint_depth(camera, altitude, math.radians(cfg.camera.depression_deg))
    flight = DecisionFlight(cfg, survey.trajectory, world.home, altitude, T0, rewind)

    n_max = int(math.ceil(max_flight_s * R)) + 1  # the log ends there even if the UAV is still flying
    err_rng = np.random.default_rng([sc.seed, 20])
    walk = pose_errors(n_max, 1.0 / R, pose_cfg["error"], pose_cfg["correlation_s"], 0.0, err_rng)
    jitter = err_rng.normal(size=(n_max, 3)) * pose_cfg["jitter"]
    jitter[:, 2] *= 0.5
    yaw_err = np.radians(0.5) * pose_errors(n_max, 1.0 / R, 1.0, pose_cfg["correlation_s"], 0.1, err_rng)[:, 0]
    T_b_c0 = make_transform(cfg.camera.extrinsic_translation, cfg.camera.extrinsic_quaternion)
    d0 = math.radians(cfg.camera.depression_deg)
    gimbal_static, _ = gimbal_transforms(cfg, topics, np.zeros(1))
    ext = np.asarray(cfg.camera.extrinsic_translation, dtype=float)
    renderer = RgbdRenderer(world.objects, camera, cam["depth_min"], cam["depth_max"], cam["depth_noise"],
                            np.random.default_rng([sc.seed, 13]))
    detector = PerPbrDetectorModel(precision if precision is not None else det_cfg["precision"],
                                   recall if recall is not None else det_cfg["recall"],
                                   np.random.default_rng([sc.seed, 21]), det_cfg["corner_noise"],
                                   det_cfg["clutter_fraction"])
    render_rng = np.random.default_rng([sc.seed, 22])
    stride = max(1, camera.width // 320)
    p_gps, p_det = _period(pose_cfg["gps_rate_hz"], R), _period(det_cfg["rate_hz"], R)
    p_range = _period(rf["rate_hz"], R)
    range_rng = np.random.default_rng([sc.seed, 23])
    if p_det == 0:
        raise ValueError("a closed loop needs detections: the scenario's detector rate is 0")
    p_map, p_search = _period(cam["rate_hz"], R), _period(cam["search_rate_hz"], R)
    p_est = p_map if cam["estimation_rate_hz"] is None else _period(cam["estimation_rate_hz"], R)
    col_topic = topics.color + ("/compressed" if cam["compressed"] else "")
    dep_topic = topics.depth + ("/compressedDepth" if cam["compressed"] else "")
    sink = ListSink()
    box: list[Replay] = []
    scored: list[tuple[FloatArray, FloatArray]] = []
    scored_t: list[float] = []
    counts = {"poses": 0, "gps": 0, "frames": 0, "detections": 0, "ranges": 0}
    true_poses: list[FloatArray] = []
    expected = survey.duration + 60.0
    tapped = {topics.pose: "pose", topics.detections: "detections", topics.tf: "tf",
              topics.rangefinder: "rangefinder"}
    mount_stream = MountStream([gimbal_static], camera.frame_id, BODY_FRAMES)
    with _TapWriter(log_path, fmt, tapped, _feeder(box, mount_stream)) as writer:
        det_times = T0 + np.arange(0, 200 * p_det + 1, p_det)[:201] / R
        cam_model, T_b_c, rate = replay_inputs(writer, topics, camera, cfg, det_times)
        replay = build_replay(cfg, cam_model, T_b_c, rate, sink)
        replay.frames.set_mount_stream(mount_stream)
        box.append(replay)
        assert replay.motion is not None
        writer.write_tf_static(topics.tf_static, [gimbal_static], t=T0)
        seen = 0
        land_t: float | None = None
        i = 0
        while i < n_max:
            t = T0 + i / R
            sp = flight.setpoint(t)
            p_true = sp[:3] - walk[i]
            q_true = yaw_quaternions(np.array([sp[3]]))[0]
            q_est = yaw_quaternions(np.array([sp[3] + yaw_err[i]]))[0]
            writer.write_pose(topics.pose, PoseStamped(t, sp[:3] + jitter[i], q_est, "map"))
            counts["poses"] += 1
            if p_range and i % p_range == 0:  # right after its pose: its log time comes next
                writer.write_range(topics.rangefinder, rangefinder_reading(renderer, p_true, q_true, t, rf, range_rng))
                counts["ranges"] += 1
            true_poses.append(np.array([t, *p_true, *q_true]))
            # the gimbal follows the mapping plan's schedule; /tf at every tick (the future is not known here)
            dep = flight.depression(t, d0)
            writer.write_tf_static(topics.tf, [Transform(t, "base_link", topics.gimbal_frame, ext,
                                                         gimbal_transforms(cfg, topics, np.array([dep]))[1][0])], t=t)
            T_b_c_true = gimbal_mount(T_b_c0, d0, np.array([dep]))[0]
            if p_gps and i % p_gps == 0:  # the GPS fix carries the estimator's position
                geo = enu_to_geodetic((sp[:3] + jitter[i])[None, :], world.gps_origin)[0]
                writer.write_gps(topics.gps, GpsFix(t, float(geo[0]), float(geo[1]), float(geo[2])))
                counts["gps"] += 1
            T_w_c = make_transform(p_true, q_true) @ T_b_c_true
            kind = flight.kind
            period = p_map if kind == MAPPING else p_est if kind == ESTIMATION else p_search
            if period and i % period == 0:
                frame = renderer.step(T_w_c, render_rng)
                assert frame.rgb is not None and frame.depth is not None
                writer.write_image(col_topic, Image(t, frame.rgb, False, topics.camera_frame), cam["compressed"])
                writer.write_image(dep_topic, Image(t, frame.depth, True, topics.camera_frame), cam["compressed"])
                writer.write_camera_info(topics.camera_info, t, camera)
                counts["frames"] += 1
            if i % p_det == 0:
                pbr_boxes, dis_boxes = boxes_from_hits(*renderer.object_hits(T_w_c, stride), stride,
                                                       det_cfg["min_pixels"])
                truth_boxes = [pbr_boxes[k] for k in sorted(pbr_boxes)]
                det: Detections = detector.step_ids(t, truth_boxes, sorted(pbr_boxes),
                                                    [dis_boxes[k] for k in sorted(dis_boxes)],
                                                    camera.width, camera.height, topics.camera_frame)
                writer.write_detections(topics.detections, det, topics.detection_family)
                scored.append((det.boxes, np.asarray(truth_boxes, dtype=float).reshape(-1, 4)))
                scored_t.append(t)
                counts["detections"] += 1
            decisions = replay.motion.decisions
            for d in decisions[seen:]:
                tg = replay.points.targets.get(d.target_id) if d.target_id is not None else None
                flight.decide(d, t, None if tg is None else np.asarray(tg.centre, dtype=float))
            seen = len(decisions)
            if flight.finished and land_t is None:
                land_t = t
            if land_t is not None and t - land_t >= REST_AFTER:
                break
            if progress is not None and i % 300 == 0:
                progress(t - T0, max(expected, t - T0))
            i += 1
        replay.finish()  # releases held detections; nothing after the last tick can be flown
    duration = float(true_poses[-1][0] - T0)
    motion_events = [dict(e) for e in sink.events if e.get("kind") == "motion"]
    decisions_path = log_path.with_name(log_path.name.split(".")[0] + ".decisions.jsonl")
    with atomic_open(decisions_path, "w") as fh:
        for e in motion_events:
            fh.write(json.dumps(e, sort_keys=True) + "\n")
    prec, rec, tp, n_det, n_true = score_detections(scored)
    sup = replay.motion.supervisor
    mapped = sorted(int(k) for k in sup.mapped)
    write_closed_loop_truth(truth, world, flight.records(float(true_poses[-1][0])), log_path, truth_path, fmt, np.asarray(true_poses),
                            camera, cfg, {"precision_target": detector.precision, "recall_target": detector.target_recall,
                                          "precision": prec, "recall": rec, "true_positives": tp,
                                          "detections": n_det, "truth_boxes": n_true, "frames": len(scored),
                                          "iou_threshold": 0.5},
                            {"decisions_file": decisions_path.name, "decisions": len(motion_events),
                             "mapped_targets": mapped, "dropped_targets": sorted(int(k) for k in sup.dropped),
                             "final_state": str(sup.state.value), "landed": flight.finished, "detection_latency_s": DETECTION_LATENCY},
                            scored_t, [b for _, b in scored])
    if progress is not None:
        progress(duration, duration)
    return ClosedLoopResult(log_path, truth_path, decisions_path, duration, counts, prec, rec, motion_events,
                            mapped, [dict(e) for e in sink.events], time.perf_counter() - wall0)


def simulate_closed_loop(sc: Scenario, cfg: Config, log_path: str | Path, truth_path: str | Path | None = None,
                         fmt: str = "ros1", seed: int | None = None, precision: float | None = None,
                         recall: float | None = None, progress: Callable[[float, float], None] | None = None
                         ) -> ClosedLoopResult:
    """:func:`run_closed_loop` with the defaults of ``pbrmap simulate`` (truth beside the log, seed override).

    A run that does not finish leaves none of its outputs (:func:`~pbrcli.sim.outputs.whole_outputs`).
    """
    import dataclasses

    if seed is not None:
        sc = dataclasses.replace(sc, seed=seed)
    log_path = Path(log_path)
    truth_path = default_truth_path(log_path) if truth_path is None else Path(truth_path)
    with whole_outputs(log_path, truth_path):
        return run_closed_loop(sc, cfg, log_path, truth_path, fmt, precision, recall, progress)
