"""The Rerun recording of a replay: RUN/recording.rrd, opened with ``rerun RUN/recording.rrd``.

What it holds, on the ``log_time`` timeline (a timestamp when the log's stamps
are Unix times, else a duration from zero):

- ``world``: the local ENU frame, z up;
- ``world/vehicle``: the body pose at every pose message; ``world/trajectory``:
  the flown path (decimated to :data:`TRAJECTORY_STEP_S`, logged at the end);
- ``world/camera``: the camera pose at each frame and its frustum (a pinhole
  with the log's intrinsics); ``world/camera/image``: the images (``--images``)
  with ``detections`` (the boxes as logged, grey) and ``tracks`` (the
  registered SORT tracks passed to the points tracker, labelled with their id);
- ``world/targets/<id>/points``: each target's points whenever they change,
  coloured by state; ``world/targets/<id>/b_cylinder``: its b-cylinder once
  converged.

The recorder is fed by the pipeline (:class:`~pbrcli.pipeline.replay.Replay`);
stages never call Rerun. The file is written to a temporary name and renamed
when the recorder closes, like every pbrmap output.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.data import Image
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import matrix_to_quat
from pbrcli.pipeline.frames import Frame
from pbrcli.viz.rrd_file import RrdFile

FloatArray = NDArray[np.float64]

#: RGB colour of a target's points per state.
STATE_COLOURS: dict[str, tuple[int, int, int]] = {
    "tracking": (255, 200, 0),
    "converging": (255, 120, 0),
    "converged": (0, 200, 80),
    "mapped": (0, 140, 255),
    "deregistered": (140, 140, 140),
}

#: Spacing (s) of the trajectory polyline's vertices.
TRAJECTORY_STEP_S = 0.5

#: Poses and frames are buffered and sent as columns this many rows at a time.
BATCH_ROWS = 512

#: Stamps above this (s) are taken as Unix times.
UNIX_TIME_FLOOR = 1e8

BCylinderOf = Callable[[Any], Mapping[str, Any] | None]


def _state_name(target: Any) -> str:
    s = getattr(target, "state", "tracking")
    return str(getattr(s, "value", s))


class RerunRecorder:
    """Writes a replay's recording to ``path`` (an .rrd file) without a viewer.

    Parameters
    ----------
    path : Path
        Final file name (``RUN/recording.rrd``).
    start : float
        The log's first stamp (s); picks a timestamp or a duration timeline.
    recording_id : str
        Stable id, so that re-recording one log gives the same id.
    b_cylinder_of : callable, optional
        ``target -> {"centre": [x, y], "z_min", "z_max", "radius"}`` or None.
    """

    def __init__(self, path: str | Path, start: float = 0.0, recording_id: str = "pbrmap-replay",
                 b_cylinder_of: BCylinderOf | None = None) -> None:
        import rerun as rr

        self._rr = rr
        self._unix = start > UNIX_TIME_FLOOR
        self._file = RrdFile(path, recording_id)
        self.rec = self._file.rec
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._b_cylinder_of = b_cylinder_of
        self._camera_logged: CameraModel | None = None
        self._trajectory: list[FloatArray] = []
        self._vehicle: list[tuple[float, FloatArray, FloatArray]] = []
        self._camera: list[tuple[float, FloatArray, FloatArray]] = []
        self._boxes: list[tuple[float, FloatArray, FloatArray, NDArray[np.int64]]] = []
        self._last_traj_t = -np.inf
        self._closed = False
        self.frames_logged = 0

    def _time(self, t: float) -> None:
        if self._unix:
            self.rec.set_time("log_time", timestamp=float(t))
        else:
            self.rec.set_time("log_time", duration=float(t))

    def pose(self, t: float, position: FloatArray, q_xyzw: FloatArray) -> None:
        """The vehicle pose at stamp ``t`` (s): position (m) and quaternion x, y, z, w."""
        self._vehicle.append((t, np.asarray(position, dtype=float), np.asarray(q_xyzw, dtype=float)))
        if t - self._last_traj_t >= TRAJECTORY_STEP_S:
            self._trajectory.append(np.array(position, dtype=np.float32))
            self._last_traj_t = t
        if len(self._vehicle) >= BATCH_ROWS:
            self._flush_transforms("world/vehicle", self._vehicle)

    def _time_column(self, times: list[float]) -> Any:
        rr = self._rr
        if self._unix:
            return rr.TimeColumn("log_time", timestamp=np.asarray(times, dtype=np.float64))
        return rr.TimeColumn("log_time", duration=np.asarray(times, dtype=np.float64))

    def _flush_transforms(self, entity: str, rows: list[tuple[float, FloatArray, FloatArray]]) -> None:
        """Send buffered (t, translation, quaternion or 3x3 rotation) rows as one column batch."""
        if not rows:
            return
        rr = self._rr
        rot = np.stack([r[2] for r in rows])
        quats = matrix_to_quat(rot) if rot.ndim == 3 else rot  # one vectorised conversion per batch
        self.rec.send_columns(entity, indexes=[self._time_column([r[0] for r in rows])],
                              columns=rr.Transform3D.columns(translation=np.stack([r[1] for r in rows]),
                                                             quaternion=quats))
        rows.clear()

    def _flush_boxes(self) -> None:
        """Send the buffered frames' boxes as columns (one log call per frame is ~100x slower)."""
        rows = self._boxes
        if not rows:
            return
        rr = self._rr
        times = self._time_column([r[0] for r in rows])
        for k, entity in ((1, "world/camera/image/detections"), (2, "world/camera/image/tracks")):
            per_frame = [r[1] if k == 1 else r[2] for r in rows]
            lengths = np.array([len(b) for b in per_frame])
            allb = np.concatenate(per_frame).reshape(-1, 4) if lengths.sum() else np.empty((0, 4))
            centers = (allb[:, :2] + allb[:, 2:]) / 2
            half = (allb[:, 2:] - allb[:, :2]) / 2
            if k == 1:
                cols = rr.Boxes2D.columns(centers=centers, half_sizes=half,
                                          colors=np.tile(np.array([180, 180, 180, 255], np.uint8), (len(allb), 1)))
            else:
                ids = np.concatenate([r[3] for r in rows]).astype(np.int64) if lengths.sum() else np.empty(0, np.int64)
                cols = rr.Boxes2D.columns(centers=centers, half_sizes=half, class_ids=ids.astype(np.uint16),
                                          labels=[f"track {i}" for i in ids])
            self.rec.send_columns(entity, indexes=[times], columns=cols.partition(lengths))
        rows.clear()

    def _pinhole(self, camera: CameraModel) -> None:
        rr = self._rr
        if self._camera_logged is camera:
            return
        self.rec.log("world/camera", rr.Pinhole(
            image_from_camera=np.asarray(camera.K, dtype=np.float32), width=camera.width,
            height=camera.height, camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=2.0), static=True)
        self._camera_logged = camera

    def frame(self, frame: Frame, track_ids: NDArray[np.int64], tracked_boxes: FloatArray) -> None:
        """One frame: camera pose, raw boxes, and the tracked boxes with their ids (buffered, sent in batches)."""
        self._pinhole(frame.camera)
        T = frame.T_w_c
        self._camera.append((frame.t, np.array(T[:3, 3]), np.array(T[:3, :3])))
        raw = np.asarray(frame.raw_boxes, dtype=np.float64).reshape(-1, 4)
        raw = raw[np.all(np.isfinite(raw), axis=1)]
        self._boxes.append((frame.t, raw, np.asarray(tracked_boxes, dtype=np.float64).reshape(-1, 4),
                            np.asarray(track_ids, dtype=np.int64).reshape(-1)))
        if len(self._boxes) >= BATCH_ROWS:
            self._flush_transforms("world/camera", self._camera)
            self._flush_boxes()
        self.frames_logged += 1

    def image(self, image: Image) -> None:
        """A colour image (RGB uint8) at its stamp."""
        rr = self._rr
        self._time(image.t)
        if image.is_depth:
            self.rec.log("world/camera/depth", rr.DepthImage(image.pixels, meter=1.0))
        else:
            self.rec.log("world/camera/image", rr.Image(image.pixels))

    def targets(self, t: float, targets: Mapping[int, Any], changed: Iterable[int]) -> None:
        """Points (coloured by state) and b-cylinders of the targets that changed at ``t`` (s)."""
        rr = self._rr
        self._time(t)
        for tid in changed:
            target = targets.get(tid)
            if target is None:
                continue
            state = _state_name(target)
            pts = np.asarray(getattr(target, "points", np.empty((0, 3))), dtype=np.float32).reshape(-1, 3)
            self.rec.log(f"world/targets/{tid}/points", rr.Points3D(
                pts, colors=STATE_COLOURS.get(state, (255, 255, 255)), radii=0.03))
            cyl = self._b_cylinder_of(target) if (
                self._b_cylinder_of is not None and state in ("converged", "mapped")) else None
            if cyl is not None:
                height = float(cyl["z_max"]) - float(cyl["z_min"])
                cx, cy = (float(v) for v in cyl["centre"])
                self.rec.log(f"world/targets/{tid}/b_cylinder", rr.Cylinders3D(
                    lengths=[height], radii=[float(cyl["radius"])],
                    centers=[[cx, cy, float(cyl["z_min"]) + height / 2]],
                    colors=STATE_COLOURS[state], fill_mode=rr.components.FillMode.MajorWireframe,
                    labels=[f"PBR {tid}"]))
            elif state == "deregistered":
                self.rec.log(f"world/targets/{tid}/b_cylinder", rr.Clear(recursive=False))

    def close(self) -> None:
        """Log the trajectory, flush and move the file to its final name."""
        if self._closed:
            return
        self._closed = True
        rr = self._rr
        self._flush_transforms("world/vehicle", self._vehicle)
        self._flush_transforms("world/camera", self._camera)
        self._flush_boxes()
        if len(self._trajectory) >= 2:
            self.rec.log("world/trajectory", rr.LineStrips3D([np.stack(self._trajectory)], colors=(255, 255, 255),
                                                             radii=0.05), static=True)
        self._file.close()

    def abort(self) -> None:
        """Drop the recording (the replay failed)."""
        if self._closed:
            return
        self._closed = True
        self._file.abort()
