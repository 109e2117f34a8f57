"""Frames: detections joined with the camera pose and intrinsics at their image stamp.

A *frame* is one detection message made usable: its boxes (validated and
undistorted), the camera-to-world transform ``T_w_c = T_w_b(t) @ T_b_c`` at
the stamp ``t`` of the image the boxes were found on, and the camera model.
``T_b_c(t)`` is the camera mount at that stamp (a fixed mount, or a gimbal's
:class:`~pbrcli.geometry.mount.MountTrack` read from ``/tf``).
``T_w_b(t)`` is interpolated from the pose stream (linear position, slerp
rotation, :class:`~pbrcli.geometry.interpolate.PoseInterpolator`).

Logs record detections late (the detector needs time), so a detection whose
stamp is ahead of the last pose is held until the pose stream passes it. A
stamp before the first pose, after the last one, or inside a gap longer than
``cfg.poses.max_gap_s`` has no pose: the frame is skipped and counted.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pbrcli.data import Detections, PoseStamped
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.interpolate import PoseInterpolator
from pbrcli.geometry.mount import MountTrack
from pbrcli.geometry.se3 import quat_to_matrix
from pbrcli.io.tf import MountStream

FloatArray = NDArray[np.float64]

#: Boxes may overhang the image by this much (px) before they count as outside.
BOX_TOLERANCE_PX = 1.0

#: Poses older than this before the oldest stamp still needed are forgotten (s).
POSE_MEMORY_S = 10.0

#: A detection waits at most this long (s of log time) for the pose stream to pass its
#: stamp; then it is skipped (``ahead_of_poses``), so that one message with a wrong
#: stamp far in the future cannot hold back every message behind it.
MAX_HOLD_S = 2.0


@dataclass(frozen=True)
class Frame:
    """One usable detection message.

    Attributes
    ----------
    t : float
        Stamp of the image the boxes were found on (s, log time).
    log_time : float
        When the detection message was recorded (s); ``>= t`` in practice.
    T_w_b, T_w_c : (4, 4) float arrays
        Body-to-world and camera-to-world transforms at ``t`` (m).
    camera : CameraModel
        Intrinsics; boxes are in its undistorted image.
    boxes : (N, 4) float array
        Valid boxes xmin, ymin, xmax, ymax (px), undistorted.
    scores : (N,) float array
        Detector confidences of ``boxes``.
    raw_boxes : (M, 4) float array
        Every box as logged (before validation and undistortion), M >= N.
    """

    t: float
    log_time: float
    T_w_b: FloatArray
    T_w_c: FloatArray
    camera: CameraModel
    boxes: FloatArray
    scores: FloatArray
    raw_boxes: FloatArray


@dataclass(frozen=True)
class Skip:
    """A detection message (or some of its boxes) that could not be used, with why."""

    t: float
    reason: str
    count: int = 1


def validate_boxes(boxes: FloatArray, scores: FloatArray, camera: CameraModel,
                   ) -> tuple[NDArray[np.bool_], dict[str, int]]:
    """Which boxes are usable, and how many were dropped for each reason.

    A box (xmin, ymin, xmax, ymax, px) is dropped when any coordinate or its
    score is not finite (``nan``), when ``xmax <= xmin`` or ``ymax <= ymin``
    (``inverted``), or when it reaches more than :data:`BOX_TOLERANCE_PX`
    beyond ``[0, width] x [0, height]`` (``outside_image``). Reasons are
    tested in that order; each box counts once.
    """
    b = np.asarray(boxes, dtype=float).reshape(-1, 4)
    s = np.asarray(scores, dtype=float).reshape(-1)
    if s.shape[0] != b.shape[0]:
        s = np.ones(b.shape[0])
    # a detection message holds a handful of boxes: plain floats beat a dozen tiny numpy calls
    tol = BOX_TOLERANCE_PX
    w, h = camera.width + tol, camera.height + tol
    ok = np.ones(b.shape[0], dtype=bool)
    dropped: dict[str, int] = {}
    for i, ((x0, y0, x1, y1), sc) in enumerate(zip(b.tolist(), s.tolist(), strict=True)):
        if not all(math.isfinite(v) for v in (x0, y0, x1, y1, sc)):
            reason = "nan"
        elif x1 <= x0 or y1 <= y0:
            reason = "inverted"
        elif x0 < -tol or y0 < -tol or x1 > w or y1 > h:
            reason = "outside_image"
        else:
            continue
        ok[i] = False
        dropped[reason] = dropped.get(reason, 0) + 1
    return ok, dropped


def undistort_boxes(boxes: FloatArray, camera: CameraModel) -> FloatArray:
    """Boxes of the undistorted image: the bounding box of the four undistorted corners.

    Identity when the camera has no distortion. Boxes are (N, 4) xmin, ymin,
    xmax, ymax in pixels.
    """
    if not camera.has_distortion or len(boxes) == 0:
        return np.asarray(boxes, dtype=float)
    b = np.asarray(boxes, dtype=float)
    corners = np.stack([b[:, [0, 1]], b[:, [2, 1]], b[:, [2, 3]], b[:, [0, 3]]], axis=1)  # (N, 4, 2)
    und = camera.undistort_pixels(corners.reshape(-1, 2)).reshape(-1, 4, 2)
    return np.concatenate([und.min(axis=1), und.max(axis=1)], axis=1)


class FrameAssembler:
    """Turns the pose and detection streams (in log order) into :class:`Frame` objects.

    Feed every pose with :meth:`add_pose` and every detection message with
    :meth:`add_detections`, in log-time order; both return the frames that
    became ready, in arrival order. :meth:`flush` at the end of the log
    releases (or skips) what is still held. Skipped frames and dropped boxes
    are returned by :meth:`take_skips` and tallied in :attr:`frames_skipped`
    and :attr:`boxes_dropped`.

    Parameters
    ----------
    camera : CameraModel
        Intrinsics of the detector's images (from CameraInfo or configuration).
    T_b_c : (4, 4) array or MountTrack
        Camera optical frame to body transform (m): fixed, or a track over
        time (a gimbal); see :meth:`set_mount`.
    max_gap_s : float
        Longest pose gap interpolated across (s).
    """

    def __init__(self, camera: CameraModel, T_b_c: FloatArray | MountTrack, max_gap_s: float) -> None:
        self.camera = camera
        self._stream: MountStream | None = None
        self.set_mount(T_b_c if isinstance(T_b_c, MountTrack) else MountTrack.constant(T_b_c))
        self.poses = PoseInterpolator(max_gap_s)
        self._held: deque[tuple[Detections, float]] = deque()
        self._now = -math.inf  # latest log time seen (s)
        self._final = False
        self._skips: list[Skip] = []
        self.frames_used = 0
        self.frames_skipped: Counter[str] = Counter()
        self.boxes_dropped: Counter[str] = Counter()
        self.poses_rejected = 0

    def set_mount(self, mount: MountTrack) -> None:
        """Use ``mount`` for the frames built from now on (a static one is kept as a matrix: no per-frame cost)."""
        self.mount = mount
        self._static: FloatArray | None = None if len(mount.stamps) > 1 else mount.static
        self.T_b_c = mount.static

    def set_mount_stream(self, stream: MountStream) -> None:
        """Take the mount from a live ``/tf`` stream (a closed-loop simulation) from now on."""
        self._stream = stream

    def mount_at(self, t: float) -> FloatArray:
        """``T_b_c`` (4, 4) at stamp ``t`` (s)."""
        if self._stream is not None:
            track = self._stream.track()
            if track is not None:
                return track.at(np.array([t]))[0]
        if self._static is not None:
            return self._static
        return self.mount.at(np.array([t]))[0]

    def step(self, message: PoseStamped | Detections, log_time: float) -> list[Frame]:
        """Take one pose or detection message recorded at ``log_time`` (s); return the frames now ready.

        The stage interface over :meth:`add_pose` and :meth:`add_detections`.
        """
        if isinstance(message, PoseStamped):
            return self.add_pose(message, log_time)
        return self.add_detections(message, log_time)

    def add_pose(self, pose: PoseStamped, log_time: float | None = None) -> list[Frame]:
        """Add one vehicle pose (recorded at ``log_time``, s); return the held frames its stamp released."""
        if log_time is not None:
            self._now = max(self._now, log_time)
        if not self.poses.append(pose.t, pose.position, pose.orientation):
            self.poses_rejected += 1
            return []
        return self._release(final=False)

    def add_detections(self, det: Detections, log_time: float) -> list[Frame]:
        """Add one detection message recorded at ``log_time`` (s); return ready frames."""
        self._now = max(self._now, log_time)
        self._held.append((det, log_time))
        return self._release(final=False)

    def flush(self) -> list[Frame]:
        """End of log: build or skip every held detection message."""
        self._final = True
        return self._release(final=True)

    def take_skips(self) -> list[Skip]:
        """The skips recorded since the last call (for events.jsonl)."""
        out, self._skips = self._skips, []
        return out

    def _skip(self, t: float, reason: str, count: int = 1) -> None:
        self._skips.append(Skip(t, reason, count))

    def _release(self, final: bool) -> list[Frame]:
        ready: list[Frame] = []
        last = self.poses.last_stamp
        while self._held:
            det, log_time = self._held[0]
            t = det.t
            if (not final and np.isfinite(t) and (last is None or t > last)
                    and self._now - log_time <= MAX_HOLD_S):
                break  # head-of-line: keep arrival order
            self._held.popleft()
            frame = self._build(det, log_time)
            if frame is not None:
                ready.append(frame)
        # Detections are logged late, but not later than POSE_MEMORY_S: older poses go,
        # so memory does not grow with the log's length.
        oldest = last
        if self._held and last is not None and math.isfinite(self._held[0][0].t):
            oldest = min(self._held[0][0].t, last)
        first = self.poses.first_stamp
        if (oldest is not None and first is not None and math.isfinite(oldest)
                and oldest - first > 2 * POSE_MEMORY_S):  # trim now and then, not on every pose
            self.poses.forget_before(oldest - POSE_MEMORY_S)
        return ready

    def _build(self, det: Detections, log_time: float) -> Frame | None:
        t = det.t
        first, last = self.poses.first_stamp, self.poses.last_stamp
        pose = self.poses.at(t) if np.isfinite(t) else None
        if pose is None:
            if not np.isfinite(t):
                reason = "nan_stamp"
            elif first is None:
                reason = "no_pose"
            elif t < first:
                reason = "before_poses"
            elif last is not None and t > last:
                reason = "after_poses" if self._final else "ahead_of_poses"
            else:
                reason = "pose_gap"
            self.frames_skipped[reason] += 1
            self._skip(t if np.isfinite(t) else log_time, reason)
            return None
        raw = np.asarray(det.boxes, dtype=float).reshape(-1, 4)
        scores = np.asarray(det.scores, dtype=float).reshape(-1)
        ok, dropped = validate_boxes(raw, scores, self.camera)
        for reason, n in dropped.items():
            self.boxes_dropped[reason] += n
            self._skip(t, f"box_{reason}", n)
        boxes = undistort_boxes(raw[ok], self.camera)
        T_w_b = np.eye(4)
        T_w_b[:3, :3] = quat_to_matrix(pose[1])
        T_w_b[:3, 3] = pose[0]
        self.frames_used += 1
        return Frame(t=float(t), log_time=float(log_time), T_w_b=T_w_b, T_w_c=T_w_b @ self.mount_at(t),
                     camera=self.camera, boxes=boxes,
                     scores=scores[ok] if scores.shape[0] == raw.shape[0] else np.ones(len(boxes)),
                     raw_boxes=raw)


class GroundEstimate:
    """The ground height under the take-off point, from the pose stream.

    Rule: MAVROS' local frame has its origin where the flight controller's
    estimator started, normally on the ground, so a log that starts on the
    ground starts near ``z = 0``. The ground height is the first pose's ``z``
    when ``|z_0| < start_tolerance`` (m) **and** the vehicle later climbs more
    than ``climb`` (m) above it (a take-off is seen). Until both hold, and for
    a log that starts in flight, the ground height is unknown (None) and the
    points tracker falls back to the configured depth range.
    """

    def __init__(self, start_tolerance: float = 1.0, climb: float = 2.0) -> None:
        self.start_tolerance = start_tolerance
        self.climb = climb
        self._z0: float | None = None
        self._decided = False
        self.ground_z: float | None = None

    def add(self, z: float) -> float | None:
        """Show one pose height (m); return the current estimate."""
        if self._decided or not np.isfinite(z):
            return self.ground_z
        if self._z0 is None:
            self._z0 = float(z)
            if abs(self._z0) >= self.start_tolerance:
                self._decided = True  # started in flight: unknown for good
            return None
        if z > self._z0 + self.climb:
            self.ground_z = self._z0
            self._decided = True
        return self.ground_z
