"""Frames: interpolated poses at detection stamps, held late detections, box checks, undistortion."""

from __future__ import annotations

import numpy as np
import pytest

from pbrcli.data import Detections, PoseStamped
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import make_transform
from pbrcli.pipeline.frames import FrameAssembler, GroundEstimate, undistort_boxes, validate_boxes

CAM = CameraModel.from_fov(640, 480, 60.0)
Q0 = np.array([0.0, 0.0, 0.0, 1.0])
T_B_C = make_transform([0.1, 0.0, -0.01], [-0.6830127, 0.6830127, -0.1830127, 0.1830127])


def pose(t: float, x: float) -> PoseStamped:
    return PoseStamped(t, np.array([x, 0.0, 10.0]), Q0)


def det(t: float, *boxes: list[float]) -> Detections:
    b = np.array(boxes, dtype=float).reshape(-1, 4)
    return Detections(t, b, np.full(len(b), 0.8))


def test_pose_is_interpolated_at_the_image_stamp_and_extrinsic_applied() -> None:
    fa = FrameAssembler(CAM, T_B_C, max_gap_s=0.5)
    assert fa.add_pose(pose(0.0, 0.0)) == []
    assert fa.add_pose(pose(0.1, 1.0)) == []
    # image stamped 0.025, logged later at 0.15: x = 0.25 by linear interpolation
    frames = fa.add_detections(det(0.025, [100, 100, 200, 200]), log_time=0.15)
    assert len(frames) == 1
    f = frames[0]
    assert f.t == 0.025 and f.log_time == 0.15
    assert f.T_w_b[:3, 3] == pytest.approx([0.25, 0.0, 10.0])
    assert np.allclose(f.T_w_c, f.T_w_b @ T_B_C)
    assert f.boxes.tolist() == [[100, 100, 200, 200]]


def test_detection_ahead_of_the_poses_waits_for_them() -> None:
    fa = FrameAssembler(CAM, T_B_C, max_gap_s=0.5)
    fa.step(pose(0.0, 0.0), 0.0)
    assert fa.step(det(0.05, [100, 100, 200, 200]), 0.06) == []  # no pose after 0.05 yet
    frames = fa.step(pose(0.1, 2.0), 0.1)
    assert len(frames) == 1 and frames[0].T_w_b[0, 3] == pytest.approx(1.0)
    assert fa.frames_used == 1 and not fa.frames_skipped


def test_stamps_without_a_pose_are_skipped_and_counted() -> None:
    fa = FrameAssembler(CAM, T_B_C, max_gap_s=0.5)
    assert fa.add_detections(det(-1.0, [1, 1, 2, 2]), 0.0) == []  # no pose yet: held
    fa.add_pose(pose(0.0, 0.0))
    fa.add_pose(pose(0.1, 0.0))
    fa.add_pose(pose(2.0, 0.0))  # a 1.9 s gap
    fa.add_detections(det(1.0, [1, 1, 2, 2]), 2.1)  # inside the gap
    fa.add_detections(det(5.0, [1, 1, 2, 2]), 5.1)  # after the last pose
    fa.add_detections(det(float("nan"), [1, 1, 2, 2]), 5.2)
    fa.flush()
    assert dict(fa.frames_skipped) == {"before_poses": 1, "pose_gap": 1, "after_poses": 1, "nan_stamp": 1}
    assert fa.frames_used == 0
    reasons = sorted(s.reason for s in fa.take_skips())
    assert reasons == ["after_poses", "before_poses", "nan_stamp", "pose_gap"]
    assert fa.take_skips() == []


def test_bad_boxes_are_dropped_and_counted_good_ones_kept() -> None:
    boxes = np.array([
        [10, 10, 50, 50],        # good
        [np.nan, 10, 50, 50],    # nan
        [50, 10, 10, 50],        # inverted
        [600, 400, 700, 470],    # outside (x > 640)
        [-30, 10, 20, 40],       # outside (x < 0)
        [0, 0, 640, 480],        # the whole image: fine
    ])
    ok, dropped = validate_boxes(boxes, np.ones(6), CAM)
    assert ok.tolist() == [True, False, False, False, False, True]
    assert dropped == {"nan": 1, "inverted": 1, "outside_image": 2}
    fa = FrameAssembler(CAM, T_B_C, 0.5)
    fa.add_pose(pose(0.0, 0.0))
    fa.add_pose(pose(0.4, 0.0))
    fa.add_pose(pose(0.8, 0.0))
    (f,) = fa.add_detections(Detections(0.5, boxes, np.ones(6)), 0.6)
    assert len(f.boxes) == 2 and len(f.raw_boxes) == 6
    assert dict(fa.boxes_dropped) == {"nan": 1, "inverted": 1, "outside_image": 2}


def test_distorted_boxes_are_undistorted() -> None:
    cam = CameraModel(K=CAM.K, width=640, height=480, distortion=np.array([-0.3, 0.1, 0.0, 0.0, 0.0]))
    box = np.array([[20.0, 20.0, 120.0, 100.0]])
    und = undistort_boxes(box, cam)
    # barrel distortion pulls the corners inwards: undistorted they lie further from the centre
    assert und[0, 0] < 20.0 and und[0, 1] < 20.0
    assert np.allclose(undistort_boxes(box, CAM), box)  # no distortion: identity


def test_pose_memory_is_bounded() -> None:
    fa = FrameAssembler(CAM, T_B_C, 0.5)
    sizes = []
    for k in range(30000):  # 1000 s at 30 Hz
        fa.add_pose(pose(k / 30.0, 0.0))
        sizes.append(len(fa.poses))
    assert max(sizes) <= 2 * 10 * 30 + 2  # at most ~2 x POSE_MEMORY_S of poses are kept
    assert max(sizes[-3000:]) == max(sizes[3000:6000])  # and it does not grow with the log


def test_ground_estimate_rule() -> None:
    g = GroundEstimate()
    for z in (0.05, 0.1, 1.0, 1.9):
        assert g.add(z) is None
    assert g.add(2.5) == pytest.approx(0.05)  # climbed > 2 m above the start
    in_flight = GroundEstimate()
    for z in (15.0, 18.0, 20.0):
        assert in_flight.add(z) is None  # started in flight: unknown


def test_a_stamp_far_ahead_of_the_poses_does_not_hold_back_the_rest() -> None:
    fa = FrameAssembler(CAM, T_B_C, max_gap_s=0.5)
    fa.add_pose(pose(0.0, 0.0), 0.0)
    fa.add_detections(det(1000.0, [100, 100, 200, 200]), 0.05)  # a wrong stamp, far in the future
    fa.add_detections(det(0.08, [100, 100, 200, 200]), 0.09)
    released = []
    for k in range(1, 40):  # 4 s of poses at 10 Hz
        released += fa.add_pose(pose(0.1 * k, 0.0), 0.1 * k)
    assert [f.t for f in released] == [0.08]  # released once the bad one stopped waiting (2 s)
    assert dict(fa.frames_skipped) == {"ahead_of_poses": 1}
