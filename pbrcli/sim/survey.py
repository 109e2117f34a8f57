"""Run a simulated survey and write it as a real flight log plus its ground truth.

The driver of the simulator (like the replay pipeline, it is the one place
that touches files): build the world, plan the flight, then step log time
at the pose rate. Each tick writes the flight controller's pose estimate
(truth + a smooth random-walk error + jitter, see :func:`pose_errors`),
and at their own periods the GPS fix, the colour + depth frame rendered
from the *true* pose (at the camera rate during estimation and mapping,
the survey rate otherwise) and the detector model's boxes. The log is
written through :class:`pbrcli.io.writer.LogWriter` (atomic), then the
truth JSON, one PLY mesh per PBR and the true trajectory
``<truth>.poses.npy`` (N, 8: t, x, y, z, qx, qy, qz, qw; the RUN folder's
poses.npy layout).

Same scenario, seed and options give the same bytes: every random draw
comes from generators seeded from the scenario seed, and no wall-clock
time is used (log time starts at :data:`T0`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter

from pbrcli.config import Config
from pbrcli.data import Detections, GpsFix, Image, PoseStamped, Transform
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.geo import enu_to_geodetic
from pbrcli.geometry.mount import gimbal_mount, pitch_matrix
from pbrcli.geometry.se3 import make_transform, matrix_to_quat
from pbrcli.io.atomic import atomic_open, atomic_path, write_json
from pbrcli.planning.bcylinder import BCylinder
from pbrcli.sim.detector import DetectorModel, boxes_from_hits, score_detections
from pbrcli.sim.flight import ESTIMATION, MAPPING, Flight, scripted_flight
from pbrcli.sim.outputs import default_truth_path, whole_outputs
from pbrcli.sim.render import RgbdRenderer
from pbrcli.sim.scenario import Scenario
from pbrcli.sim.shapes import Mesh
from pbrcli.sim.truth import log_sha256, world_truth
from pbrcli.sim.world import World, build_world

FloatArray = NDArray[np.float64]

T0 = 1_600_000_000.0  # log time of the take-off (s): fixed, never the wall clock
REST_AFTER = 1.0  # s of poses logged after landing


@dataclass(frozen=True)
class Topics:
    """Topic names and frames of one log flavour."""

    pose: str
    gps: str
    color: str
    depth: str
    camera_info: str
    detections: str
    tf_static: str
    camera_frame: str
    detection_family: str
    tf: str = "/tf"
    gimbal_frame: str = "camera_gimbal_link"
    rangefinder: str = "/mavros/distance_sensor/rangefinder_pub"


ROS1_TOPICS = Topics("/mavros/local_position/pose", "/mavros/global_position/global", "/r200/rgb/image_raw",
                     "/r200/depth/image_raw", "/r200/rgb/camera_info", "/darknet_ros/bounding_boxes", "/tf_static",
                     "r200_rgb_optical_frame", "darknet")
ROS2_TOPICS = Topics("/mavros/local_position/pose", "/mavros/global_position/global", "/camera/color/image_raw",
                     "/camera/aligned_depth_to_color/image_raw", "/camera/color/camera_info", "/detections",
                     "/tf_static", "camera_color_optical_frame", "vision_msgs")


@dataclass(frozen=True)
class SurveyResult:
    """What a simulated survey wrote and measured."""

    log: Path
    truth: Path
    duration: float
    counts: dict[str, int]
    precision: float
    recall: float


def pose_errors(n: int, dt: float, std: float, correlation_s: float, jitter: float,
                rng: np.random.Generator) -> FloatArray:
    """Position errors (n, 3) m of a GPS/EKF estimate: an Ornstein-Uhlenbeck walk plus white jitter.

    ``e_k = a e_{k-1} + std sqrt(1 - a^2) w_k`` with ``a = exp(-dt / tau)``
    has stationary std ``std`` and correlation time ``tau``; it starts at 0
    (the local frame's origin is where the estimator started). Vertical
    errors are half the horizontal ones (barometer-aided).
    """
    a = math.exp(-dt / correlation_s)
    w = rng.normal(size=(n, 3)) * std * math.sqrt(1.0 - a * a)
    w[0] = 0.0
    walk = lfilter([1.0], [1.0, -a], w, axis=0)
    out = walk + rng.normal(size=(n, 3)) * jitter
    out[:, 2] *= 0.5
    return np.asarray(out)


def yaw_quaternions(yaw: FloatArray) -> FloatArray:
    """Quaternions (N, 4) x, y, z, w of pure yaw rotations (roll and pitch neglected, as the method does)."""
    return np.column_stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)])


def sim_camera(sc: Scenario, cfg: Config) -> CameraModel:
    """The simulated camera: the scenario's size and field of view, else the configuration's."""
    c = sc.sections["camera"]
    w = c["width"] if c["width"] is not None else cfg.camera.width
    h = c["height"] if c["height"] is not None else cfg.camera.height
    fov = c["hfov_deg"] if c["hfov_deg"] is not None else cfg.camera.hfov_deg
    return CameraModel.from_fov(int(w), int(h), float(fov))


def flight_for(world: World, cfg: Config, camera: CameraModel, truth: dict[str, Any]) -> Flight:
    """The scripted flight over a world, visiting each PBR's true centre and b-cylinder."""
    sc = world.scenario
    f = sc.sections["flight"]
    area = sc.sections["area"]
    (x0, y0), (x1, y1) = area["min"], area["max"]
    region = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)
    altitude = float(f["altitude"]) if f["altitude"] is not None else cfg.motion.search_altitude
    targets = []
    for p in truth["pbrs"]:
        c = p["b_cylinder"]
        cyl = BCylinder((c["centre"][0], c["centre"][1]), c["z_min"], c["z_max"], c["radius"])
        targets.append((int(p["id"]), cyl.centre_3d, cyl))
    return scripted_flight(cfg, camera, region, world.home, altitude, targets, f["line_spacing"],
                           f["search"], f["estimation"], f["mapping"], ground=world.heightfield.height_at)


def gimbal_transforms(cfg: Config, topics: Topics, depression: FloatArray) -> tuple[Transform, FloatArray]:
    """The gimbal's fixed part and its joint: (static gimbal -> camera transform, joint quaternions (T, 4)).

    The chain is ``base_link -> gimbal frame`` (on ``/tf``: the configured
    camera position, pitched ``depression`` rad about the body's y axis) then
    ``gimbal frame -> camera optical frame`` (on ``/tf_static``: the
    configured mount's rotation with its own depression taken out), so that
    at ``camera.depression_deg`` the chain is exactly the configured mount
    (:func:`~pbrcli.geometry.mount.gimbal_mount`).
    """
    d0 = math.radians(cfg.camera.depression_deg)
    T_b_c0 = make_transform(cfg.camera.extrinsic_translation, cfg.camera.extrinsic_quaternion)
    R_g_c = pitch_matrix(-d0)[:3, :3] @ T_b_c0[:3, :3]
    static = Transform(T0, topics.gimbal_frame, topics.camera_frame, np.zeros(3), matrix_to_quat(R_g_c[None])[0])
    d = np.asarray(depression, dtype=float).reshape(-1)
    joint = np.column_stack([np.zeros_like(d), np.sin(d / 2), np.zeros_like(d), np.cos(d / 2)])
    return static, joint


def gimbal_ticks(depression: FloatArray, period: int) -> NDArray[np.bool_]:
    """Pose ticks at which ``/tf`` carries the gimbal: every ``period`` ticks, and each tick next to a change.

    Between two written values the depression is then constant or changing
    at a constant rate, so the reader's interpolation gives back the flown
    gimbal exactly at every tick.
    """
    d = np.asarray(depression, dtype=float)
    change = np.abs(np.diff(d)) > 1e-12
    write = np.zeros(len(d), bool)
    write[::max(1, period)] = True
    write[0] = write[-1] = True
    write[:-1] |= change
    write[1:] |= change
    return write


def _period(rate_hz: float, pose_rate: float) -> int:
    """A stream's period in pose ticks (0 = never)."""
    return 0 if rate_hz <= 0 else max(1, int(round(pose_rate / rate_hz)))


def write_mesh_ply(path: Path, mesh: Mesh) -> None:
    """Write a triangle mesh with vertex colours as binary PLY, atomically."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mesh.vertices),
                                  o3d.utility.Vector3iVector(mesh.triangles.astype(np.int32)))
    m.vertex_colors = o3d.utility.Vector3dVector(mesh.colors)
    with atomic_path(path) as tmp:
        tmp_ply = tmp.with_name(tmp.name + ".ply")  # Open3D picks the format from the extension
        try:
            o3d.io.write_triangle_mesh(tmp_ply, m, write_ascii=False, compressed=False)
            tmp_ply.replace(tmp)
        finally:
            tmp_ply.unlink(missing_ok=True)


def _combined(a: Mesh, b: Mesh) -> Mesh:
    return Mesh(np.vstack([a.vertices, b.vertices]),
                np.vstack([a.triangles, b.triangles + len(a.vertices)]).astype(np.int32),
                np.vstack([a.colors, b.colors]))


def run_survey(sc: Scenario, cfg: Config, log_path: str | Path, truth_path: str | Path, fmt: str = "ros1",
               precision: float | None = None, recall: float | None = None,
               progress: Callable[[int, int], None] | None = None) -> SurveyResult:
    """Simulate the scripted survey of scenario ``sc`` and write the log and its ground truth.

    ``fmt`` is a :class:`~pbrcli.io.writer.LogWriter` format; ``precision``
    and ``recall`` override the scenario's detector targets; ``progress`` is
    called with (ticks done, ticks in all).
    """
    from pbrcli.io.writer import LogWriter

    log_path, truth_path = Path(log_path), Path(truth_path)
    world = build_world(sc)
    truth = world_truth(world)
    camera = sim_camera(sc, cfg)
    topics = ROS1_TOPICS if fmt == "ros1" else ROS2_TOPICS
    camera = CameraModel(K=camera.K, width=camera.width, height=camera.height, frame_id=topics.camera_frame)
    flight = flight_for(world, cfg, camera, truth)
    cam, det_cfg, pose_cfg = sc.sections["camera"], sc.sections["detector"], sc.sections["pose"]
    R = float(pose_cfg["rate_hz"])
    n = int(math.ceil((flight.duration + REST_AFTER) * R)) + 1
    tick_t = np.arange(n) / R
    pos, yaw, seg_idx = flight.sample(tick_t)
    q = yaw_quaternions(yaw)
    err_rng = np.random.default_rng([sc.seed, 10])
    err = pose_errors(n, 1.0 / R, pose_cfg["error"], pose_cfg["correlation_s"], pose_cfg["jitter"], err_rng)
    yaw_err = np.radians(0.5) * pose_errors(n, 1.0 / R, 1.0, pose_cfg["correlation_s"], 0.1, err_rng)[:, 0]
    q_est = yaw_quaternions(yaw + yaw_err)
    est = pos + err
    geo = enu_to_geodetic(est, world.gps_origin)
    T_b_c0 = make_transform(cfg.camera.extrinsic_translation, cfg.camera.extrinsic_quaternion)
    depression = flight.depression(tick_t, math.radians(cfg.camera.depression_deg))
    T_b_c = gimbal_mount(T_b_c0, math.radians(cfg.camera.depression_deg), depression)
    gimbal_static, joint_q = gimbal_transforms(cfg, topics, depression)
    tf_tick = gimbal_ticks(depression, int(round(R)))
    ext = np.asarray(cfg.camera.extrinsic_translation, dtype=float)
    renderer = RgbdRenderer(world.objects, camera, cam["depth_min"], cam["depth_max"], cam["depth_noise"],
                            np.random.default_rng([sc.seed, 13]))
    detector = DetectorModel(precision if precision is not None else det_cfg["precision"],
                             recall if recall is not None else det_cfg["recall"],
                             np.random.default_rng([sc.seed, 11]), det_cfg["corner_noise"],
                             det_cfg["clutter_fraction"])
    render_rng = np.random.default_rng([sc.seed, 12])
    stride = max(1, camera.width // 320)  # the detector sees boxes to 2 px at 640 x 480
    p_gps, p_det = _period(pose_cfg["gps_rate_hz"], R), _period(det_cfg["rate_hz"], R)
    p_map, p_search = _period(cam["rate_hz"], R), _period(cam["search_rate_hz"], R)
    est_rate = cam["estimation_rate_hz"]
    p_est = p_map if est_rate is None else _period(est_rate, R)
    kinds = [s.kind for s in flight.segments]
    scored: list[tuple[FloatArray, FloatArray]] = []
    scored_t: list[float] = []
    counts = {"poses": 0, "gps": 0, "frames": 0, "detections": 0}
    col_topic = topics.color + ("/compressed" if cam["compressed"] else "")
    dep_topic = topics.depth + ("/compressedDepth" if cam["compressed"] else "")
    with LogWriter(log_path, fmt) as writer:
        writer.write_tf_static(topics.tf_static, [gimbal_static], t=T0)
        for i in range(n):
            t = T0 + float(tick_t[i])
            writer.write_pose(topics.pose, PoseStamped(t, est[i], q_est[i], "map"))
            counts["poses"] += 1
            if tf_tick[i]:
                writer.write_tf_static(topics.tf, [Transform(t, "base_link", topics.gimbal_frame, ext, joint_q[i])], t=t)
                counts["tf"] = counts.get("tf", 0) + 1
            if p_gps and i % p_gps == 0:
                writer.write_gps(topics.gps, GpsFix(t, float(geo[i, 0]), float(geo[i, 1]), float(geo[i, 2])))
                counts["gps"] += 1
            T_w_c = make_transform(pos[i], q[i]) @ T_b_c[i]
            kind = kinds[int(seg_idx[i])]
            period = p_map if kind == MAPPING else p_est if kind == ESTIMATION else p_search
            if period and i % period == 0:
                frame = renderer.step(T_w_c, render_rng)
                assert frame.rgb is not None and frame.depth is not None
                writer.write_image(col_topic, Image(t, frame.rgb, False, topics.camera_frame), cam["compressed"])
                writer.write_image(dep_topic, Image(t, frame.depth, True, topics.camera_frame), cam["compressed"])
                writer.write_camera_info(topics.camera_info, t, camera)
                counts["frames"] += 1
            if p_det and i % p_det == 0:
                pbr_boxes, dis_boxes = boxes_from_hits(*renderer.object_hits(T_w_c, stride), stride,
                                                       det_cfg["min_pixels"])
                truth_boxes = [pbr_boxes[k] for k in sorted(pbr_boxes)]
                det: Detections = detector.step(t, truth_boxes, [dis_boxes[k] for k in sorted(dis_boxes)],
                                                camera.width, camera.height, topics.camera_frame)
                writer.write_detections(topics.detections, det, topics.detection_family)
                scored.append((det.boxes, np.asarray(truth_boxes, dtype=float).reshape(-1, 4)))
                scored_t.append(t)
                counts["detections"] += 1
            if progress is not None and (i % 30 == 0 or i == n - 1):
                progress(i + 1, n)
    prec, rec, tp, n_det, n_true = score_detections(scored)
    truth["_detection_frames"] = (scored_t, [b for _, b in scored])
    _write_truth(truth, world, flight, log_path, truth_path, fmt, tick_t, pos, q, camera, cfg,
                 {"precision_target": detector.precision, "recall_target": detector.recall,
                  "precision": prec, "recall": rec, "true_positives": tp, "detections": n_det,
                  "truth_boxes": n_true, "frames": len(scored), "iou_threshold": 0.5})
    return SurveyResult(log_path, truth_path, flight.duration, counts, prec, rec)


def _write_truth(truth: dict[str, Any], world: World, flight: Flight, log_path: Path, truth_path: Path, fmt: str,
                 tick_t: FloatArray, pos: FloatArray, q: FloatArray, camera: CameraModel, cfg: Config,
                 detector: dict[str, Any]) -> None:
    stem = truth_path.name[:-5] if truth_path.name.endswith(".json") else truth_path.name
    mesh_dir = truth_path.parent / f"{stem}.meshes"
    for p, rec in zip(world.pbrs, truth["pbrs"], strict=True):
        write_mesh_ply(mesh_dir / f"pbr_{p.index}_rock.ply", p.rock)
        write_mesh_ply(mesh_dir / f"pbr_{p.index}.ply", _combined(p.rock, p.pedestal))
        rec["mesh_file"] = f"{stem}.meshes/pbr_{p.index}.ply"
        rec["rock_mesh_file"] = f"{stem}.meshes/pbr_{p.index}_rock.ply"
    traj = np.column_stack([T0 + tick_t, pos, q])
    with atomic_open(truth_path.parent / f"{stem}.poses.npy", "wb") as fh:
        np.save(fh, traj, allow_pickle=False)
    truth["trajectory_file"] = f"{stem}.poses.npy"
    # The true box of every PBR the detector could see, per detection message, for evaluate's
    # per-frame precision and recall: t (F,), offsets (F + 1,) into boxes (B, 4) xmin, ymin, xmax, ymax.
    frame_t, frame_boxes = truth.pop("_detection_frames")
    offsets = np.concatenate([[0], np.cumsum([len(b) for b in frame_boxes])]).astype(np.int64)
    boxes = np.concatenate([*frame_boxes, np.zeros((0, 4))]).astype(np.float64)
    with atomic_open(truth_path.parent / f"{stem}.boxes.npz", "wb") as fh:
        np.savez(fh, t=np.asarray(frame_t, dtype=np.float64), offsets=offsets, boxes=boxes)
    truth["detection_frames_file"] = f"{stem}.boxes.npz"
    truth["log"] = {"path": log_path.name, "format": fmt, "sha256": log_sha256(log_path),
                    "start": T0, "end": float(T0 + tick_t[-1])}
    truth["camera"] = {"K": np.asarray(camera.K).round(9).tolist(), "width": camera.width, "height": camera.height,
                       "T_b_c_translation": list(cfg.camera.extrinsic_translation),
                       "T_b_c_quaternion": list(cfg.camera.extrinsic_quaternion),
                       "mount_depression_deg": cfg.camera.depression_deg,
                       "gimbal": "pitched about the body's y axis, logged on /tf (docs/simulator.md)"}
    truth["flight"] = [{"kind": s.kind, "target": s.target, "t_start": round(T0 + s.t_start, 6),
                        "t_end": round(T0 + s.t_end, 6)} for s in flight.segments]
    truth["detector"] = detector
    write_json(truth_path, truth)


def simulate(sc: Scenario, cfg: Config, log_path: str | Path, truth_path: str | Path | None = None,
             fmt: str = "ros1", seed: int | None = None, precision: float | None = None,
             recall: float | None = None, progress: Callable[[int, int], None] | None = None) -> SurveyResult:
    """:func:`run_survey` with the defaults of ``pbrmap simulate`` (truth beside the log, seed override).

    A run that does not finish leaves none of its outputs (:func:`~pbrcli.sim.outputs.whole_outputs`).
    """
    import dataclasses

    if seed is not None:
        sc = dataclasses.replace(sc, seed=seed)
    log_path = Path(log_path)
    truth_path = default_truth_path(log_path) if truth_path is None else Path(truth_path)
    with whole_outputs(log_path, truth_path):
        return run_survey(sc, cfg, log_path, truth_path, fmt, precision, recall, progress)
