"""Reconstruct one target: read its frames from the log, fuse (or SfM), clean, write its folder.

This is the body of one worker process of ``pbrmap reconstruct``. It reads
only what one target needs: the colour and depth messages of the log in the
target's mapping pass (or, without one, those whose pose sees the
b-cylinder), and writes ``RUN/reconstructions/<id>/``: ``dense.ply``,
``compact.ply``, ``compact.laz``, ``cloud.rrd`` and, last,
``reconstruction.json`` (every file atomically, so a folder whose
reconstruction.json says ``ok`` is complete).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.config import Config, config_from_dict
from pbrcli.data import Image
from pbrcli.errors import BadMessage
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.mount import MountTrack
from pbrcli.io.atomic import remove_temporaries, write_json
from pbrcli.io.clouds import Cloud, write_laz, write_ply
from pbrcli.reconstruction import NotReconstructed
from pbrcli.reconstruction.clean import BCylinder, CloudCleaner
from pbrcli.reconstruction.frames import CameraPoses, in_windows, pair_by_stamp, sees_cylinder
from pbrcli.reconstruction.refine import PoseRefiner
from pbrcli.reconstruction.rgbd import TsdfIntegrator

FloatArray = NDArray[np.float64]
Progress = Callable[[str, int, int], None]

#: Messages whose receive time is this close (s) to a mapping span are decoded; their header stamp decides.
WINDOW_SLACK_S = 1.0
#: the frames seeing the target anywhere in the log replace the mapping pass's when more than this times as many
PASS_SHORTFALL = 1.25

FILES = ("dense.ply", "compact.ply", "compact.laz", "cloud.rrd")


@dataclass(frozen=True)
class TargetJob:
    """Everything a worker needs for one target (plain data: it crosses a process boundary)."""

    run_path: str
    target_id: int
    b_cylinder: dict[str, Any]
    windows: list[tuple[float, float]]
    log_paths: list[str]
    color_topic: str | None
    depth_topic: str | None
    camera: dict[str, Any]
    T_b_c: list[list[float]]
    config: dict[str, Any]
    method: str
    recording_id: str = "pbrmap-replay"
    #: run.json's mount source; "tf" (a gimbal) makes the worker re-read the mount from the log's transforms
    mount_source: str = "config"
    tf_static_topic: str | None = None
    tf_topic: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def out_dir(self) -> Path:
        return Path(self.run_path) / "reconstructions" / str(self.target_id)


@dataclass
class Frames:
    """The frames selected for one target, with counts of what was paired, dropped and why."""

    colors: list[NDArray[np.uint8]] = field(default_factory=list)
    depths: list[NDArray[np.float32]] = field(default_factory=list)
    stamps: list[float] = field(default_factory=list)
    T_w_c: FloatArray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    selection: str = "mapping_pass"
    counts: dict[str, int] = field(default_factory=dict)
    bad_messages: dict[str, int] = field(default_factory=dict)


def camera_from_dict(d: Mapping[str, Any]) -> CameraModel:
    """The camera model of run.json's ``camera`` object."""
    return CameraModel(K=np.asarray(d["K"], dtype=float), width=int(d["width"]), height=int(d["height"]),
                       distortion=np.asarray(d.get("distortion") or np.zeros(5), dtype=float),
                       frame_id=str(d.get("frame_id", "")))


class _Decoder:
    """Decodes each log message at most once (the mapping pass and the frames seeing the target share many)."""

    def __init__(self) -> None:
        self._done: dict[int, Image | str] = {}

    def __call__(self, msgs: list[Any], bad: dict[str, int], what: str) -> list[Image]:
        """Decoded images; a message that does not decode is counted in ``bad`` under "what: reason"."""
        from pbrcli.io.messages import to_image

        out = []
        for m in msgs:
            got = self._done.get(id(m))
            if got is None:
                try:
                    got = to_image(m.decode(), m.msgtype)
                except BadMessage as exc:
                    got = exc.message
                self._done[id(m)] = got
            if isinstance(got, str):
                key = f"{what}: {got}"
                bad[key] = bad.get(key, 0) + 1
            else:
                out.append(got)
        return out


def _no_frames_reason(what: str, n_bad: int, bad: Mapping[str, int], other: int) -> str:
    if n_bad:
        first = next(k for k in bad if k.startswith(what))
        return f"no usable {what} frame: {n_bad} {what} messages could not be decoded ({first.split(': ', 1)[1]})"
    other_name = "depth" if what == "color" else "colour"
    return f"{other} {other_name} frames but no {'colour' if what == 'color' else 'depth'} frame in the pass"


def job_mount(job: TargetJob, camera: CameraModel) -> MountTrack:
    """The camera mount of the job: re-read from the log's ``/tf`` for a gimbal (as replay read it), else run.json's."""
    from pbrcli.io.logs import open_log
    from pbrcli.io.tf import read_mount
    from pbrcli.pipeline.source import BODY_FRAMES

    fixed = MountTrack.constant(np.asarray(job.T_b_c, dtype=float))
    if job.mount_source != "tf" or job.tf_topic is None:
        return fixed
    with open_log([Path(p) for p in job.log_paths]) as log:
        found = read_mount(log, job.tf_static_topic, job.tf_topic, camera.frame_id, BODY_FRAMES)
    return found.track if found.track is not None else fixed


def load_frames(job: TargetJob, cfg: Config, camera: CameraModel, need_depth: bool) -> Frames:
    """Read, decode, pair and pose the target's frames (see the module text).

    The mapping pass, unless the frames that see the b-cylinder anywhere in
    the log (as for a log without decisions) are more than
    ``PASS_SHORTFALL`` times as many usable frames: then the UAV did not
    fly the pass where the decisions put it (a scripted survey, an
    operator's own path: the camera looked elsewhere for part of that
    window), and those frames are taken instead, with
    ``counts["mapping_pass_used"]`` saying how many the pass had.
    """
    raw, cam_poses = _read(job, cfg, camera, need_depth)
    decode = _Decoder()
    try:
        frames: Frames | None = _assemble(job, cfg, camera, need_depth, raw, cam_poses, decode)
        short: NotReconstructed | None = None
    except NotReconstructed as exc:
        frames, short = None, exc
    if not job.windows:
        assert frames is not None
        return frames
    n_pass = 0 if frames is None else len(frames.colors)
    try:
        seen = _assemble(replace(job, windows=[]), cfg, camera, need_depth, raw, cam_poses, decode)
    except NotReconstructed:
        if frames is None and short is not None:
            raise short from None
        assert frames is not None
        return frames
    if frames is None or len(seen.colors) > PASS_SHORTFALL * n_pass:
        seen.counts["mapping_pass_used"] = n_pass
        return seen
    return frames


def _topics(job: TargetJob, need_depth: bool) -> list[str]:
    if job.color_topic is None:
        raise NotReconstructed("the log has no colour image topic")
    if need_depth and job.depth_topic is None:
        raise NotReconstructed("the log has no depth image topic (try --method sfm)")
    return [job.color_topic] + ([job.depth_topic] if need_depth and job.depth_topic else [])


def _in_pass(job: TargetJob, log_time: float) -> bool:
    return any(a - WINDOW_SLACK_S <= log_time <= b + WINDOW_SLACK_S for a, b in job.windows)


def _seeing(cfg: Config, camera: CameraModel, cyl: BCylinder, cam_poses: CameraPoses, log_time: float) -> bool:
    rc = cfg.reconstruction
    T = cam_poses.at(log_time)
    return T is not None and bool(sees_cylinder(T[None], camera, cyl, rc.depth_min, rc.depth_max)[0])


#: A log message kept by :func:`_read`, with whether it is in the mapping pass and whether its pose sees the target.
_Kept = tuple[Any, bool, bool]


def _read(job: TargetJob, cfg: Config, camera: CameraModel, need_depth: bool
          ) -> tuple[dict[str, list[_Kept]], CameraPoses]:
    """One pass over the log: the image messages in the mapping pass or seeing the b-cylinder (undecoded).

    Both selections come from this one read, each message tagged with both
    tests (:func:`load_frames` may need the second selection); the camera
    poses with them.
    """
    from pbrcli.io.logs import open_log

    cyl = BCylinder.from_dict(job.b_cylinder)
    poses = np.load(Path(job.run_path) / "poses.npy", allow_pickle=False)
    cam_poses = CameraPoses(poses, job_mount(job, camera), cfg.poses.max_gap_s)
    topics = _topics(job, need_depth)
    raw: dict[str, list[_Kept]] = {t: [] for t in topics}
    with open_log(job.log_paths) as log:
        for m in log.messages(topics):
            in_pass = bool(job.windows) and _in_pass(job, m.log_time)
            seeing = _seeing(cfg, camera, cyl, cam_poses, m.log_time)
            if in_pass or seeing:
                raw[m.topic].append((m, in_pass, seeing))
    return raw, cam_poses


def _assemble(job: TargetJob, cfg: Config, camera: CameraModel, need_depth: bool, raw: dict[str, list[_Kept]],
              cam_poses: CameraPoses, decode: _Decoder) -> Frames:
    """The frames of one selection: the mapping pass (``job.windows``) or, without windows, those seeing the target."""
    rc = cfg.reconstruction
    cyl = BCylinder.from_dict(job.b_cylinder)
    use_windows = bool(job.windows)

    def selected(topic: str | None) -> list[Any]:
        return [m for m, in_pass, seeing in raw.get(topic or "", []) if (in_pass if use_windows else seeing)]

    counts: dict[str, int] = {}
    bad: dict[str, int] = {}
    colors = decode(selected(job.color_topic), bad, "color")
    depths = decode(selected(job.depth_topic), bad, "depth") if need_depth and job.depth_topic else []
    if use_windows:
        colors = [c for c in colors if in_windows(np.array([c.t]), job.windows)[0]]
        depths = [d for d in depths if in_windows(np.array([d.t]), job.windows)[0]]
    counts["color_frames"], counts["depth_frames"] = len(colors), len(depths)
    n_bad = {w: sum(v for k, v in bad.items() if k.startswith(w)) for w in ("color", "depth")}
    counts["bad_color_messages"], counts["bad_depth_messages"] = n_bad["color"], n_bad["depth"]
    if not colors and (depths or n_bad["color"]):
        raise NotReconstructed(_no_frames_reason("color", n_bad["color"], bad, len(depths)))
    if need_depth:
        if colors and not depths:
            raise NotReconstructed(_no_frames_reason("depth", n_bad["depth"], bad, len(colors)))
        pairing = pair_by_stamp(np.array([c.t for c in colors]), np.array([d.t for d in depths]),
                                rc.color_depth_max_dt)
        counts["paired"] = len(pairing)
        counts["unpaired_color"], counts["unpaired_depth"] = pairing.unpaired_color, pairing.unpaired_depth
        if len(pairing) == 0 and colors:
            raise NotReconstructed(
                f"no depth frame within {rc.color_depth_max_dt} s of a colour frame "
                f"({len(colors)} colour, {len(depths)} depth)")
        pairs: list[tuple[Image, Image | None]] = [
            (colors[i], depths[j]) for i, j in zip(pairing.color_index, pairing.depth_index, strict=True)]
    else:
        pairs = [(c, None) for c in colors]
    out = Frames(selection="mapping_pass" if use_windows else "visibility", counts=counts, bad_messages=bad)
    poses_list = []
    for c, d in pairs:
        t = d.t if d is not None else c.t
        if (c.width, c.height) != (camera.width, camera.height) or (
                d is not None and (d.width, d.height) != (camera.width, camera.height)):
            counts["wrong_size"] = counts.get("wrong_size", 0) + 1
            continue
        T = cam_poses.at(t)
        if T is None:
            counts["no_pose"] = counts.get("no_pose", 0) + 1
            continue
        if not use_windows and not sees_cylinder(T[None], camera, cyl, rc.depth_min, rc.depth_max)[0]:
            counts["not_seeing_target"] = counts.get("not_seeing_target", 0) + 1
            continue
        if d is not None:
            dp = np.asarray(d.pixels, dtype=np.float32)
            ok = np.isfinite(dp) & (dp >= rc.depth_min) & (dp <= rc.depth_max)
            if not ok.any():
                counts["depth_all_invalid"] = counts.get("depth_all_invalid", 0) + 1
                continue
            out.depths.append(dp)
        out.colors.append(np.asarray(c.pixels, dtype=np.uint8))
        out.stamps.append(float(t))
        poses_list.append(T)
    out.T_w_c = np.asarray(poses_list, dtype=float).reshape(-1, 4, 4)
    counts["used"] = len(out.colors)
    return out


def fuse_rgbd(frames: Frames, camera: CameraModel, cfg: Config, progress: Progress,
              report: dict[str, Any], cylinder: BCylinder | None = None) -> Cloud:
    """Refine the poses (when configured) and fuse the frames into a TSDF; the extracted surface."""
    rc = cfg.reconstruction
    T = frames.T_w_c
    colors, depths = frames.colors, frames.depths
    t0 = time.perf_counter()
    if rc.refine_poses:
        progress("refine", 0, 1)
        res = PoseRefiner(camera, rc.depth_min, rc.depth_max).step(frames.colors, frames.depths, T)
        T = res.T_w_c
        report["pose_corrections"] = {
            **res.summary(),
            "per_frame": [{"t": t, "translation_m": float(a), "rotation_deg": float(b)}
                          for t, a, b in zip(frames.stamps, res.translation_correction,
                                             res.rotation_correction_deg, strict=True)]}
        if res.connected is not None and res.connected.any() and not res.connected.all():
            # Frames that no accepted odometry edge ties to the rest keep their logged
            # pose, decimetres off the refined others: fusing them would smear the surface.
            keep = np.flatnonzero(res.connected)
            colors, depths, T = [colors[k] for k in keep], [depths[k] for k in keep], T[keep]
        progress("refine", 1, 1)
    else:
        report["pose_corrections"] = None
    t1 = time.perf_counter()
    region = None if cylinder is None else cylinder.enlarged(rc.crop_margin)
    tsdf = TsdfIntegrator(camera, rc.voxel_size, rc.sdf_trunc_voxels, rc.depth_min, rc.depth_max, region=region)
    n = len(colors)
    report["frames_fused"] = n
    for k in range(n):
        tsdf.step(colors[k], depths[k], T[k])
        progress("integrate", k + 1, n)
    cloud = tsdf.extract()
    t2 = time.perf_counter()
    report["timings_s"].update({"refine": t1 - t0, "integrate": t2 - t1})
    report["integration_fps"] = n / (t2 - t1) if t2 > t1 else None
    return cloud


def write_rrd(path: Path, target_id: int, dense: Cloud, compact: Cloud, cylinder: BCylinder,
              recording_id: str) -> None:
    """The target's clouds as a Rerun recording (static entities under ``world/targets/<id>/``).

    The recording id is the replay's, so that ``rerun RUN/recording.rrd
    RUN/reconstructions/*/cloud.rrd`` shows the clouds in the replay's scene.
    """
    import rerun as rr

    from pbrcli.viz.rrd_file import RrdFile

    with RrdFile(path, recording_id) as out:
        base = f"world/targets/{int(target_id)}/reconstruction"
        out.rec.log(f"{base}/dense", rr.Points3D(dense.points, colors=dense.colors, radii=0.005), static=True)
        out.rec.log(f"{base}/compact", rr.Points3D(compact.points, colors=compact.colors, radii=0.02), static=True)


def _failed(job: TargetJob, report: dict[str, Any], reason: str) -> dict[str, Any]:
    report.update(status="failed", reason=reason)
    write_json(job.out_dir / "reconstruction.json", report)
    return report


def reconstruct_target(job: TargetJob, progress: Progress | None = None) -> dict[str, Any]:
    """Reconstruct one target; returns (and writes) its reconstruction.json content.

    A target that cannot be reconstructed gets ``status: failed`` with the
    reason; any other error propagates (it is a bug or a broken RUN).
    """
    cfg = config_from_dict(job.config)
    rc = cfg.reconstruction
    prog: Progress = progress or (lambda stage, done, total: None)
    camera = camera_from_dict(job.camera)
    cylinder = BCylinder.from_dict(job.b_cylinder)
    report: dict[str, Any] = {
        "format_version": 1, "target": job.target_id, "method": job.method, "status": "running",
        "voxel_size": rc.voxel_size, "compact_voxel": rc.compact_voxel, "crop_margin": rc.crop_margin,
        "refine_poses": rc.refine_poses if job.method == "rgbd" else None,
        "b_cylinder": job.b_cylinder, "mapping_windows": [[a, b if np.isfinite(b) else None] for a, b in job.windows],
        "timings_s": {},
    }
    remove_temporaries(job.out_dir)  # a killed earlier run's half files: this one rewrites them all
    if cylinder.radius > cfg.motion.max_mapping_radius:
        # As the motion supervisor does not map it: such a crop holds a rock's surroundings
        # (blender_field seed 1: 9 M dense points for a 4.87 m radius).
        return _failed(job, report, f"b-cylinder radius {cylinder.radius:.2f} m is more than "
                                    f"motion.max_mapping_radius = {cfg.motion.max_mapping_radius:g} m: "
                                    "not a single rock")
    t0 = time.perf_counter()
    prog("read", 0, 1)
    try:
        frames = load_frames(job, cfg, camera, need_depth=job.method == "rgbd")
    except NotReconstructed as exc:
        return _failed(job, report, exc.message)
    report["timings_s"]["read"] = time.perf_counter() - t0
    report.update(selection=frames.selection, frames=frames.counts, bad_messages=frames.bad_messages,
                  frames_used=len(frames.colors),
                  frame_stamps=[frames.stamps[0], frames.stamps[-1]] if frames.stamps else None)
    prog("read", 1, 1)
    if len(frames.colors) < rc.min_frames:
        return _failed(job, report, f"too few usable frames: {len(frames.colors)} < reconstruction.min_frames "
                                    f"= {rc.min_frames}")
    try:
        if job.method == "rgbd":
            fused = fuse_rgbd(frames, camera, cfg, prog, report, cylinder)
        else:
            from pbrcli.reconstruction.sfm import reconstruct_sfm

            fused = reconstruct_sfm(frames.colors, frames.T_w_c, camera, cfg, prog, report)
    except NotReconstructed as exc:
        return _failed(job, report, exc.message)
    if len(fused) == 0:
        return _failed(job, report, "the fusion produced no surface (depth never agreed between frames)")
    t1 = time.perf_counter()
    prog("clean", 0, 1)
    res = CloudCleaner(rc.crop_margin, rc.outlier_neighbours, rc.outlier_std_ratio, rc.compact_voxel).step(
        fused, cylinder)
    report["timings_s"]["clean"] = time.perf_counter() - t1
    report["points"] = {"fused": res.n_fused, "cropped": res.n_cropped, "outliers": res.n_outliers,
                        "dense": len(res.dense), "compact": len(res.compact)}
    if len(res.dense) == 0:
        return _failed(job, report, "no reconstructed point inside the b-cylinder (the pass did not see it?)")
    lo, hi = res.dense.bounds()
    report["bounds"] = {"min": lo, "max": hi}
    t2 = time.perf_counter()
    out = job.out_dir
    write_ply(out / "dense.ply", res.dense)
    write_ply(out / "compact.ply", res.compact)
    write_laz(out / "compact.laz", res.compact)
    write_rrd(out / "cloud.rrd", job.target_id, res.dense, res.compact, cylinder, job.recording_id)
    report["timings_s"]["write"] = time.perf_counter() - t2
    report["timings_s"]["total"] = time.perf_counter() - t0
    report["files"] = list(FILES)
    report.update(status="ok", reason=None)
    write_json(out / "reconstruction.json", report)
    prog("done", 1, 1)
    return report


def is_complete(out_dir: Path) -> bool:
    """True when ``out_dir`` holds a reconstruction.json with status ok and every file it lists."""
    import json

    p = out_dir / "reconstruction.json"
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return bool(data.get("status") == "ok" and all((out_dir / f).is_file() for f in data.get("files", FILES)))
