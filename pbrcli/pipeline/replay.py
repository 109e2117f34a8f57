"""The Replay driver: log messages in, stages stepped in log time, events and targets out.

:class:`Replay` is fed decoded messages in log-time order (poses, detection
messages, images, bad messages) by :func:`pbrcli.pipeline.source.replay_log`
(which reads the log) or by the simulator. For every message it

1. advances the log-time :class:`~pbrcli.pipeline.ticks.TickClock` and runs
   a tracking iteration (``PointsTracker.tick``) for every timer period
   without a detection message;
2. turns detection messages into frames (:class:`~pbrcli.pipeline.frames.FrameAssembler`:
   interpolated pose, extrinsic, validated and undistorted boxes);
3. steps SORT on the frame's boxes and passes the registered tracks matched
   in this frame to ``PointsTracker.step``, with ``searching`` from the
   motion supervisor (always True when there is none);
4. collects every event (targets, skipped frames, bad messages) for
   ``events.jsonl`` and hands everything to the recorders.

The driver owns no randomness: the points tracker gets the one seeded
generator. It never writes files itself; its sinks do.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from pbrcli.config import Config
from pbrcli.data import Detections, Image, PoseStamped, RangeReading
from pbrcli.geometry.camera import CameraModel
from pbrcli.motion.ground import ground_point
from pbrcli.pipeline.frames import Frame, FrameAssembler, GroundEstimate
from pbrcli.pipeline.motion_link import MotionLink, build_supervisor
from pbrcli.pipeline.ticks import TickClock

FloatArray = NDArray[np.float64]
Event = dict[str, Any]


class SortStage(Protocol):
    """What the driver needs of :class:`pbrcli.perception.sort.SortTracker`."""

    def step(self, boxes: FloatArray, scores: FloatArray | None = None) -> Any: ...


class PointsStage(Protocol):
    """What the driver needs of the 3D points tracker (engineer D1's PointsTracker)."""

    @property
    def targets(self) -> Mapping[int, Any]: ...

    def all_targets(self) -> list[Any]: ...

    def step(self, view: Any, boxes: FloatArray, track_ids: NDArray[np.int64], searching: bool) -> list[Any]: ...

    def tick(self, t: float) -> list[Any]: ...


class Recorder(Protocol):
    """Receives what the replay saw and did (the Rerun recorder is one)."""

    def pose(self, t: float, position: FloatArray, q_xyzw: FloatArray) -> None: ...

    def frame(self, frame: Frame, track_ids: NDArray[np.int64], tracked_boxes: FloatArray) -> None: ...

    def image(self, image: Image) -> None: ...

    def targets(self, t: float, targets: Mapping[int, Any], changed: Iterable[int]) -> None: ...

    def close(self) -> None: ...


class EventSink(Protocol):
    """Where events go (``RunWriter.events`` or a list's append in tests)."""

    def add(self, event: Mapping[str, Any]) -> None: ...


class ListSink:
    """An :class:`EventSink` that keeps the events in a list (tests, the simulator)."""

    def __init__(self) -> None:
        self.events: list[Mapping[str, Any]] = []

    def add(self, event: Mapping[str, Any]) -> None:
        """Keep one event."""
        self.events.append(event)


@dataclass
class ReplayCounts:
    """What a replay counted: the closing summary's figures."""

    messages: int = 0
    detection_messages: int = 0
    poses: int = 0
    images: int = 0
    ticks: int = 0
    frames_used: int = 0
    frames_skipped: Counter[str] = field(default_factory=Counter)
    boxes_dropped: Counter[str] = field(default_factory=Counter)
    boxes_used: int = 0
    boxes_tracked: int = 0
    bad_messages: Counter[str] = field(default_factory=Counter)  # "topic: reason"
    images_bad_size: int = 0
    rangefinder_readings: int = 0
    ground_points: int = 0  # readings that measured a distance, with a pose to place them
    warnings: list[str] = field(default_factory=list)


def target_event_dict(ev: Any) -> Event:
    """A stage's TargetEvent as an events.jsonl object (uses its ``to_json_dict`` when it has one)."""
    if hasattr(ev, "to_json_dict"):
        out: Event = dict(ev.to_json_dict())
        return out
    return {"t": ev.t, "kind": ev.kind, "id": ev.target_id, **dict(ev.data)}


_CHANGING_KINDS = frozenset({"target_created", "target_update", "target_state", "target_deregistered",
                             "target_duplicate"})


class Replay:
    """Drives SORT and the points tracker over decoded log messages in log-time order.

    Parameters
    ----------
    camera : CameraModel
        The detector images' intrinsics.
    T_b_c : (4, 4) array
        Camera-to-body transform (m).
    sort : SortStage
        A SortTracker built with min_hits / max_age in frames.
    points : PointsStage
        The 3D points tracker (holds the seeded generator).
    timer_hz : float
        Tracking-iteration timer rate (Hz), ``cfg.points.timer_hz``.
    max_gap_s : float
        Longest pose gap interpolated across (s).
    events : EventSink
        Receives every event dict.
    view_factory : callable
        ``(t, T_w_c, camera, ground_z) -> view`` object the points tracker's
        ``step`` takes (its CameraView).
    recorders : sequence of Recorder
    on_target_events : callable, optional
        Called with each batch of the points tracker's events (the motion supervisor's input).
    pose_sink : callable, optional
        ``(t, position, quaternion)`` for every accepted pose (RUN/poses.npy).
    motion : MotionLink, optional
        The motion supervisor's link, fed after every tracking iteration;
        ``searching`` then comes from its state.
    on_deregistered : callable, optional
        Called once with each target the points tracker deregisters (after
        the recorders have drawn it), to save its points; the target's points
        are then released (``release_points``) so that memory does not grow
        with the log's length.
    searching : callable, optional
        ``() -> bool``: whether the UAV is searching now (from the motion
        supervisor); always searching when absent.
    """

    def __init__(self, camera: CameraModel, T_b_c: FloatArray, sort: SortStage, points: PointsStage,
                 timer_hz: float, max_gap_s: float, events: EventSink,
                 view_factory: Callable[[float, FloatArray, CameraModel, float | None], Any],
                 recorders: Sequence[Recorder] = (), searching: Callable[[], bool] | None = None,
                 on_target_events: Callable[[list[Any]], None] | None = None,
                 pose_sink: Callable[[float, FloatArray, FloatArray], None] | None = None,
                 motion: MotionLink | None = None,
                 on_deregistered: Callable[[Any], None] | None = None) -> None:
        self.camera = camera
        self.frames = FrameAssembler(camera, T_b_c, max_gap_s)
        self.sort = sort
        self.points = points
        self.clock = TickClock(timer_hz)
        self.ground = GroundEstimate()
        self.events = events
        self.view_factory = view_factory
        self.recorders = list(recorders)
        self.motion = motion
        if searching is None:
            searching = (lambda: motion.searching) if motion is not None else (lambda: True)
        self._searching = searching
        self.uav_position: FloatArray | None = None
        self.uav_orientation: FloatArray | None = None
        self.uav_yaw: float | None = None
        self._on_target_events = on_target_events
        self._pose_sink = pose_sink
        self._on_deregistered = on_deregistered
        self._n_spilled = 0  # deregistered targets (PointsTracker.history) handed to on_deregistered
        self.counts = ReplayCounts()
        self.last_time: float | None = None

    # --- input, one call per log message, in log-time order ---------------------------

    def pose(self, pose: PoseStamped, log_time: float) -> None:
        """A vehicle pose message."""
        self._advance(log_time, False)
        self.counts.poses += 1
        self.ground.add(float(pose.position[2]))
        rejected = self.frames.poses_rejected
        ready = self.frames.add_pose(pose, log_time)
        if self.frames.poses_rejected > rejected:
            self.bad_message("pose", "pose not finite or not increasing in time", log_time, advance=False)
        else:
            self.uav_position = np.asarray(pose.position, dtype=float)
            self.uav_orientation = np.asarray(pose.orientation, dtype=float)
            x, y, z, w = (float(v) for v in pose.orientation)
            # heading of the body x axis: yaw of the ZYX Euler angles
            self.uav_yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
            if self._pose_sink is not None:
                self._pose_sink(pose.t, pose.position, pose.orientation)
            for r in self.recorders:
                r.pose(pose.t, pose.position, pose.orientation)
        self._run_frames(ready)

    def detections(self, det: Detections, log_time: float) -> None:
        """A detection message (boxes found on the image stamped ``det.t``)."""
        self._advance(log_time, True)
        self.counts.detection_messages += 1
        self._run_frames(self.frames.add_detections(det, log_time))

    def image(self, image: Image, log_time: float) -> bool:
        """A decoded colour image (only when images are recorded or detected on).

        Returns False (and counts a ``bad_message``) when its size disagrees
        with the camera model; such an image is neither recorded nor detected on.
        """
        self._advance(log_time, False)
        self.counts.images += 1
        if (image.width, image.height) != (self.camera.width, self.camera.height):
            self.counts.images_bad_size += 1
            self.events.add({"t": image.t, "kind": "bad_message", "topic": "color",
                             "reason": f"image size {image.width}x{image.height} disagrees with CameraInfo "
                                       f"{self.camera.width}x{self.camera.height}"})
            return False
        for r in self.recorders:
            r.image(image)
        return True

    def rangefinder(self, reading: RangeReading, log_time: float) -> None:
        """A downward rangefinder reading: placed with the latest pose, it is a ground point for the supervisor."""
        self._advance(log_time, False)
        self.counts.rangefinder_readings += 1
        if self.uav_position is None or self.uav_orientation is None:
            return
        point = ground_point(self.uav_position, self.uav_orientation, reading)
        if point is None:
            return
        self.counts.ground_points += 1
        if self.motion is not None:
            self.motion.supervisor.observe_ground(point)

    def other(self, log_time: float) -> None:
        """Any other message: only advances the clock."""
        self._advance(log_time, False)

    def bad_message(self, topic: str, reason: str, log_time: float, advance: bool = True) -> None:
        """A message that could not be decoded or used (counted, reported, skipped)."""
        if advance:
            self._advance(log_time, False)
        self.counts.bad_messages[f"{topic}: {reason}"] += 1
        self.events.add({"t": log_time, "kind": "bad_message", "topic": topic, "reason": reason})

    def warn(self, message: str, t: float) -> None:
        """A log-level warning (e.g. no CameraInfo: configured intrinsics used)."""
        self.counts.warnings.append(message)
        self.events.add({"t": t, "kind": "log_warning", "message": message})

    def finish(self) -> ReplayCounts:
        """End of log: release held detections and close the recorders; return the counts."""
        self._run_frames(self.frames.flush())
        self._flush_skips()
        c = self.counts
        c.frames_used = self.frames.frames_used
        c.frames_skipped = Counter(self.frames.frames_skipped)
        c.boxes_dropped = Counter(self.frames.boxes_dropped)
        for r in self.recorders:
            r.close()
        return c

    @property
    def ground_z(self) -> float | None:
        """The ground height estimate (m), see :class:`~pbrcli.pipeline.frames.GroundEstimate`."""
        return self.ground.ground_z

    # --- internals ----------------------------------------------------------------

    def _advance(self, log_time: float, is_detection: bool) -> None:
        self.counts.messages += 1
        self.last_time = log_time
        for t in self.clock.step(log_time, is_detection):
            self.counts.ticks += 1
            self._target_events(self.points.tick(t), t)

    def _run_frames(self, frames: list[Frame]) -> None:
        self._flush_skips()
        for frame in frames:
            self._run_frame(frame)
        self._flush_skips()

    def _flush_skips(self) -> None:
        for s in self.frames.take_skips():
            ev: Event = {"t": s.t, "kind": "frame_skipped", "reason": s.reason}
            if s.count != 1:
                ev["count"] = s.count
            self.events.add(ev)

    def _run_frame(self, frame: Frame) -> None:
        self.counts.boxes_used += len(frame.boxes)
        tracked = self.sort.step(frame.boxes, frame.scores)
        ids = np.asarray(tracked.ids, dtype=np.int64)
        matched = np.asarray(tracked.registered, dtype=bool) & (np.asarray(tracked.detection_index) >= 0)
        ids = ids[matched]
        # the detector's box, not the filter's: the points tracker measures the image
        boxes = frame.boxes[np.asarray(tracked.detection_index)[matched]].reshape(-1, 4)
        self.counts.boxes_tracked += len(ids)
        for r in self.recorders:
            r.frame(frame, ids, boxes)
        view = self.view_factory(frame.t, frame.T_w_c, frame.camera, self.ground.ground_z)
        self._target_events(self.points.step(view, boxes, ids, self._searching()), frame.t)

    def _target_events(self, evs: list[Any], t: float) -> None:
        changed: list[int] = []
        for ev in evs:
            d = target_event_dict(ev)
            self.events.add(d)
            if d["kind"] in _CHANGING_KINDS:
                changed.append(int(d["id"]))
        if self._on_target_events is not None and evs:
            self._on_target_events(evs)
        if self.motion is not None:
            for d in self.motion.step(t, self.points.targets, set(changed), self.uav_position, self.points,
                                      self.uav_yaw):
                self.events.add(d)
                if d["kind"] in _CHANGING_KINDS:
                    changed.append(int(d["id"]))
        if changed and self.recorders:
            known = {tg.id: tg for tg in getattr(self.points, "history", ())}
            known.update(self.points.targets)
            ids = list(dict.fromkeys(changed))
            for r in self.recorders:
                r.targets(t, known, ids)
        if self._on_deregistered is not None:
            self._spill_deregistered(self._on_deregistered)

    def _spill_deregistered(self, sink: Callable[[Any], None]) -> None:
        """Hand each newly deregistered target to ``sink``, then release its points."""
        history = getattr(self.points, "history", ())
        while self._n_spilled < len(history):
            target = history[self._n_spilled]
            self._n_spilled += 1
            sink(target)
            release = getattr(target, "release_points", None)
            if release is not None:
                release()


def sort_frames(cfg: Config, detection_rate_hz: float) -> tuple[int, int]:
    """SORT's (min_hits, max_age) in frames.

    ``cfg.sort.min_hits`` / ``max_age`` when given (non-zero), else
    ``T_bbox_hit`` / ``T_bbox_missing`` seconds at the log's detection rate
    (``max(1, round(seconds * rate))``, :func:`~pbrcli.perception.sort.frames_from_seconds`).
    A log without a usable rate (one message) takes the authors' 30 Hz.
    """
    from pbrcli.perception.sort import frames_from_seconds

    rate = detection_rate_hz if detection_rate_hz > 0 and np.isfinite(detection_rate_hz) else 30.0
    min_hits = cfg.sort.min_hits or frames_from_seconds(cfg.sort.t_bbox_hit_s, rate)
    max_age = cfg.sort.max_age or frames_from_seconds(cfg.sort.t_bbox_missing_s, rate)
    return min_hits, max_age


def build_replay(cfg: Config, camera: CameraModel, T_b_c: FloatArray, detection_rate_hz: float,
                 events: EventSink, recorders: Sequence[Recorder] = (),
                 pose_sink: Callable[[float, FloatArray, FloatArray], None] | None = None,
                 plan_sink: Callable[[int, str, Mapping[str, Any]], str] | None = None,
                 motion: bool = True, on_deregistered: Callable[[Any], None] | None = None) -> Replay:
    """A :class:`Replay` with the real stages: SORT, the points tracker and the motion supervisor.

    The one ``numpy.random.Generator`` of the run is ``default_rng(cfg.seed)``
    and goes to the points tracker (SORT and the supervisor draw nothing).
    With ``motion=False`` there is no supervisor and the UAV counts as
    searching throughout (new targets may be generated at any time).
    ``on_deregistered`` is :class:`Replay`'s (save a deregistered target's points).
    """
    from pbrcli.perception.points import CameraView, PointsTracker
    from pbrcli.perception.sort import SortTracker

    min_hits, max_age = sort_frames(cfg, detection_rate_hz)
    rng = np.random.default_rng(cfg.seed)
    sort = SortTracker(max_age=max_age, min_hits=min_hits, iou_threshold=cfg.sort.iou_threshold)
    points = PointsTracker(cfg.points, rng)
    link = MotionLink(build_supervisor(cfg, camera), plan_sink) if motion else None
    return Replay(camera, T_b_c, sort, points, cfg.points.timer_hz, cfg.poses.max_gap_s, events,
                  view_factory=CameraView, recorders=recorders, pose_sink=pose_sink, motion=link,
                  on_deregistered=on_deregistered)


def b_cylinder_record(target: Any) -> dict[str, Any] | None:
    """The target's b-cylinder as in targets.json, for converged and mapped targets (else None).

    Fitted to the target's points by :func:`pbrcli.planning.bcylinder.fit_b_cylinder`
    (H1 ∩ H2 of method.md); None when the cloud is degenerate.
    """
    from pbrcli.planning.bcylinder import fit_b_cylinder
    from pbrcli.planning.errors import PlanError

    state = str(getattr(target.state, "value", target.state))
    if state not in ("converged", "mapped"):
        return None
    try:
        return fit_b_cylinder(target.points).to_dict()
    except PlanError:
        return None


def target_records(replay: Replay, points_file: Callable[[Any], str | None]) -> list[dict[str, Any]]:
    """targets.json's records of every target the replay created, by id.

    ``points_file(target)`` saves the target's final points and returns the
    RUN-relative file name (or None).
    """
    out = []
    for tg in replay.points.all_targets():
        rec = dict(tg.to_record())
        rec["b_cylinder"] = b_cylinder_record(tg)
        rec["points_file"] = points_file(tg)
        out.append(rec)
    return out
