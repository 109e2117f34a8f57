"""Bad messages, property-based: arbitrary values through the conversions and the pipeline stages.

Streams of log messages are drawn by hypothesis with NaN and infinite
positions, zero-norm and huge quaternions, stamps and log times going
backwards or repeating, duplicated messages, boxes outside the image or
inverted, absurd scores, images of zero or negative size. They go through
the conversions (pbrcli.io.messages) and the real stages (frames, SORT, the
points tracker, the motion supervisor) the way ``pbrmap replay`` feeds them:
a BadMessage is counted and skipped, nothing else may be raised, the run
goes on to the end, and what it writes is strict JSON with finite numbers.
"""

from __future__ import annotations

import io
import json
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from test_io_messages import ROS1, ROS2

from pbrcli.config import load_config
from pbrcli.data import Detections, PoseStamped
from pbrcli.errors import BadMessage
from pbrcli.geometry.camera import CameraModel
from pbrcli.io import messages as conv
from pbrcli.perception.sort import SortTracker
from pbrcli.pipeline.frames import FrameAssembler
from pbrcli.pipeline.replay import build_replay, target_records
from pbrcli.pipeline.run_folder import EventLog, jsonable

W, H = 160, 120
CAMERA = CameraModel.from_fov(W, H, 70.0)
T_B_C = np.array([[0.0, 0, 1, 0.1], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]])

wild = st.floats(allow_nan=True, allow_infinity=True, width=64)
tame = st.floats(-50.0, 50.0, allow_nan=False)
maybe_wild = st.one_of(tame, tame, tame, wild)  # mostly usable values, so that the stages get exercised

quaternion = st.one_of(
    st.tuples(tame, tame, tame, tame),
    st.just((0.0, 0.0, 0.0, 0.0)),
    st.just((1e308, 1e308, 0.0, 0.0)),  # its norm overflows
    st.tuples(wild, wild, wild, wild),
    st.just((0.0, 0.0, 0.0, 1.0)),
)
pixel = st.one_of(st.floats(-20.0, W + 20.0), wild)
box = st.tuples(pixel, pixel, pixel, pixel)
score = st.one_of(st.floats(0.0, 1.0), st.floats(-1e300, 1e300), wild)


@st.composite
def streams(draw: Any) -> list[tuple[str, float, Any]]:
    """(kind, log_time, message fields) in log order, with jitter, repeats and duplicates."""
    n = draw(st.integers(5, 60))
    t = 100.0
    out: list[tuple[str, float, Any]] = []
    for _ in range(n):
        t += draw(st.sampled_from([0.0, 0.05, 0.1, 0.33, -0.2, 2.5]))  # repeats, backwards steps, gaps
        kind = draw(st.sampled_from(["pose", "pose", "det", "det", "dup", "info", "image"]))
        if kind == "dup" and out:
            out.append(out[-1])
            continue
        if kind in ("pose", "dup"):
            stamp = draw(st.one_of(st.just(t), st.just(t - 1.0), wild))
            pos = (draw(maybe_wild), draw(maybe_wild), draw(st.one_of(st.floats(0.0, 30.0), wild)))
            out.append(("pose", t, (stamp, pos, draw(quaternion))))
        elif kind == "det":
            stamp = draw(st.one_of(st.just(t - 0.3), st.just(t), wild))
            boxes = draw(st.lists(st.tuples(box, score), max_size=4))
            out.append(("det", t + draw(st.sampled_from([0.0, 0.3, -0.1])), (stamp, boxes)))
        elif kind == "info":
            out.append(("info", t, (draw(st.integers(-5, 2000)), draw(st.integers(-5, 2000)), draw(maybe_wild))))
        else:
            out.append(("image", t, (draw(st.integers(-3, 4)), draw(st.integers(-3, 4)))))
    return out


MUTATIONS = ("pose_nan", "pose_inf", "quat_zero", "quat_overflow", "stamp_back", "stamp_repeat", "duplicate",
             "box_outside", "box_inverted", "box_nan", "score_absurd", "det_stamp_nan", "log_time_back",
             "image_size", "camera_info")


@st.composite
def flights(draw: Any) -> list[tuple[str, float, Any]]:
    """A steady flight over a rock seen in every frame (so SORT and the points tracker work), then damaged."""
    n = draw(st.integers(20, 70))
    out: list[tuple[str, float, Any]] = []
    jitter = draw(st.lists(st.floats(-2.0, 2.0), min_size=4 * n, max_size=4 * n))
    for k in range(n):
        t = 100.0 + 0.1 * k
        out.append(("pose", t, (t, (0.05 * k, 0.0, 10.0), (0.0, 0.0, 0.0, 1.0))))
        b = tuple(c + j for c, j in zip((70.0, 50.0, 90.0, 70.0), jitter[4 * k: 4 * k + 4], strict=True))
        out.append(("det", t + 0.05, (t - 0.05, [(b, 0.9)])))
    for _ in range(draw(st.integers(0, 12))):
        i = draw(st.integers(0, len(out) - 1))
        kind, lt, fields = out[i]
        m = draw(st.sampled_from(MUTATIONS))
        if m == "duplicate":
            out.insert(i, out[i])
        elif m == "log_time_back":
            out[i] = (kind, lt - draw(st.floats(0.01, 5.0)), fields)
        elif m in ("image_size", "camera_info"):
            out.insert(i, ("image", lt, (draw(st.integers(-3, 0)), 4)) if m == "image_size"
                       else ("info", lt, (draw(st.integers(-5, 5)), 3, draw(wild))))
        elif kind == "pose":
            stamp, pos, q = fields
            if m == "pose_nan":
                pos = (math.nan, pos[1], pos[2])
            elif m == "pose_inf":
                pos = (pos[0], -math.inf, pos[2])
            elif m == "quat_zero":
                q = (0.0, 0.0, 0.0, 0.0)
            elif m == "quat_overflow":
                q = (1e308, 1e308, 0.0, 0.0)
            elif m == "stamp_back":
                stamp -= draw(st.floats(0.01, 3.0))
            elif m == "stamp_repeat":
                stamp = out[i - 2][2][0] if i >= 2 and out[i - 2][0] == "pose" else stamp
            out[i] = (kind, lt, (stamp, pos, q))
        elif kind == "det":
            stamp, boxes = fields
            (b, sc), rest = boxes[0], boxes[1:]
            if m == "box_outside":
                b = (b[0] + 500.0, b[1], b[2] + 500.0, b[3])
            elif m == "box_inverted":
                b = (b[2], b[1], b[0], b[3])
            elif m == "box_nan":
                b = (b[0], math.nan, b[2], b[3])
            elif m == "score_absurd":
                sc = draw(st.sampled_from([-3.0, 7.5, 1e300, math.nan, -math.inf]))
            elif m == "det_stamp_nan":
                stamp = math.nan
            elif m == "stamp_back":
                stamp -= draw(st.floats(0.5, 30.0))
            out[i] = (kind, lt, (stamp, [(b, sc), *rest]))
    return out


def _pose_msg(stamp: float, pos: tuple[float, ...], q: tuple[float, ...], ros1: bool) -> Any:
    w = ROS1 if ros1 else ROS2
    header = w.header(stamp if math.isfinite(stamp) and 0 <= stamp < 4e9 else 1.0)
    msg = w.new("geometry_msgs/msg/PoseStamped", header=header, pose=w._pose(list(pos), list(q)))
    return msg


def _det_msg(stamp: float, boxes: list[Any]) -> Any:
    w = ROS2
    header = w.header(stamp if math.isfinite(stamp) and 0 <= stamp < 4e9 else 1.0)
    dets = [w._detection2d(header.stamp.sec + header.stamp.nanosec * 1e-9, "",
                           np.array(b, dtype=float), s, "pbr") for b, s in boxes]
    return w.new("vision_msgs/msg/Detection2DArray", header=header, detections=dets)


def _strict_json(obj: Any) -> None:
    json.dumps(jsonable(obj), allow_nan=False)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(stream=st.one_of(flights(), flights(), streams()), ros1=st.booleans())
def test_replay_counts_and_skips_every_bad_message_and_goes_on(stream: list[tuple[str, float, Any]],
                                                               ros1: bool) -> None:
    cfg = load_config(None, ["points.m=200"])
    buf = io.StringIO()
    log = EventLog(buf)
    replay = build_replay(cfg, CAMERA, T_B_C, 10.0, log)
    bad = 0
    for kind, lt, fields in stream:
        try:
            if kind == "pose":
                replay.pose(conv.to_pose(_pose_msg(*fields, ros1=ros1), "geometry_msgs/msg/PoseStamped"), lt)
            elif kind == "det":
                replay.detections(conv.to_detections(_det_msg(*fields), "vision_msgs/msg/Detection2DArray"), lt)
            elif kind == "info":
                w, h, f = fields
                msg = ROS2.new("sensor_msgs/msg/CameraInfo", header=ROS2.header(1.0), width=max(w, 0),
                               height=max(h, 0), k=np.array([f, 0, w / 2, 0, f, h / 2, 0, 0, 1.0]))
                conv.to_camera_model(msg)
                replay.other(lt)
            else:
                w, h = fields
                pixels = np.zeros((max(h, 0), max(w, 0), 3), np.uint8)
                msg = ROS2.new("sensor_msgs/msg/Image", header=ROS2.header(1.0), height=h, width=w,
                               encoding="rgb8", step=3 * w, data=pixels.reshape(-1))
                replay.image(conv.to_image(msg, "sensor_msgs/msg/Image"), lt)
        except BadMessage as exc:
            bad += 1
            replay.bad_message(kind, exc.message, lt)
    counts = replay.finish()
    log.close()
    event(f"frames used: {'some' if counts.frames_used else 'none'}; boxes tracked: "
          f"{'some' if counts.boxes_tracked else 'none'}; targets: {'some' if replay.points.all_targets() else 'none'}")
    assert counts.messages == len(stream)
    assert sum(counts.bad_messages.values()) >= bad
    def refuse(constant: str) -> None:
        pytest.fail(f"non-finite number {constant} in events.jsonl")

    for line in buf.getvalue().splitlines():
        ev = json.loads(line, parse_constant=refuse)
        assert math.isfinite(ev["t"])
    records = target_records(replay, lambda tg: None)
    _strict_json(records)
    for r in records:
        assert np.all(np.isfinite(r["centre"]))


@settings(max_examples=80, deadline=None)
@given(poses=st.lists(st.tuples(wild, st.tuples(maybe_wild, maybe_wild, maybe_wild), quaternion), max_size=20),
       dets=st.lists(st.tuples(wild, st.lists(st.tuples(box, score), max_size=5)), max_size=10))
def test_frames_from_any_poses_and_boxes_are_finite_and_inside_the_image(
        poses: list[Any], dets: list[Any]) -> None:
    fa = FrameAssembler(CAMERA, T_B_C, 0.5)
    frames = []
    # Poses arrive as they are, including the unconverted ones: the assembler is the last line of defence.
    t = 100.0
    for k, (stamp, pos, q) in enumerate(poses):
        t += 0.1
        s = t if k % 3 else stamp
        frames += fa.add_pose(PoseStamped(s, np.array(pos, float), np.array(q, float)))
    for stamp, boxes in dets:
        arr = np.array([b for b, _ in boxes], float).reshape(-1, 4)
        sc = np.array([s for _, s in boxes], float)
        frames += fa.add_detections(Detections(100.0 + (stamp if math.isfinite(stamp) else 0.0) % 3, arr, sc), t)
    frames += fa.flush()
    for f in frames:
        assert np.all(np.isfinite(f.T_w_c)) and np.all(np.isfinite(f.boxes))
        if len(f.boxes):
            assert np.all(f.boxes[:, 2] >= f.boxes[:, 0]) and np.all(f.boxes[:, 3] >= f.boxes[:, 1])
            assert f.boxes.min() >= -1.0 - 1e-6 and f.boxes[:, [0, 2]].max() <= W + 1.0 + 1e-6
        R = f.T_w_c[:3, :3]
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-6)


@settings(max_examples=80, deadline=None)
@given(frames=st.lists(st.lists(st.tuples(st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6),
                                                     st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)),
                                           st.floats(-1e300, 1e300)), max_size=6), max_size=25))
def test_sort_takes_any_finite_boxes_inverted_or_huge(frames: list[Any]) -> None:
    tracker = SortTracker(max_age=2, min_hits=1, iou_threshold=0.3)
    for boxes in frames:
        arr = np.array([b for b, _ in boxes], float).reshape(-1, 4)
        sc = np.array([s for _, s in boxes], float)
        out = tracker.step(arr, sc)
        ids = np.asarray(out.ids)
        assert len(ids) == len(set(ids.tolist()))
        assert len(np.asarray(out.boxes)) == len(ids)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_sort_survives_a_non_finite_box_as_documented(value: float) -> None:
    """SORT expects screened boxes (frames and the MOT reader screen them) but must not break on one."""
    tracker = SortTracker(max_age=2, min_hits=1, iou_threshold=0.3)
    good = np.array([[10.0, 10.0, 40.0, 40.0]])
    first = tracker.step(good)
    out = tracker.step(np.array([[value, 10.0, 40.0, 40.0], [10.0, 10.0, 40.0, 40.0]]))
    ids = np.asarray(out.ids)
    finite = np.all(np.isfinite(np.asarray(out.boxes)), axis=1)
    assert np.asarray(out.registered)[finite].tolist() == [True]  # the good track goes on
    assert ids[finite].tolist() == np.asarray(first.ids).tolist()
    later = tracker.step(good)
    assert np.all(np.isfinite(np.asarray(later.boxes)))  # the bad track is gone at the next predict
    assert np.asarray(later.ids).tolist() == np.asarray(first.ids).tolist()
