from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.interpolate import PoseInterpolator, slerp
from pbrcli.geometry.se3 import invert, make_transform, transform_points, wrap_angle, yaw_of


def q_yaw(deg: float) -> np.ndarray:
    return Rotation.from_euler("z", deg, degrees=True).as_quat()


def test_interpolation_is_linear_in_position_and_slerp_in_rotation() -> None:
    interp = PoseInterpolator(max_gap_s=1.0)
    assert interp.append(10.0, [0, 0, 0], q_yaw(0))
    assert interp.append(10.5, [1, 2, 3], q_yaw(90))
    p, q = interp.at(10.125)
    assert np.allclose(p, [0.25, 0.5, 0.75])
    assert Rotation.from_quat(q).as_euler("zyx", degrees=True)[0] == pytest.approx(22.5)
    assert np.allclose(interp.at(10.5)[0], [1, 2, 3])


def test_no_pose_outside_the_stream_or_across_a_long_gap() -> None:
    interp = PoseInterpolator(max_gap_s=0.2)
    for t in (0.0, 0.1, 0.2, 1.0):
        interp.append(t, [t, 0, 0], q_yaw(0))
    assert interp.at(-0.01) is None and interp.at(1.01) is None
    assert interp.at(0.6) is None  # inside the 0.8 s gap
    assert interp.at(0.15) is not None and interp.at(1.0) is not None


def test_bad_poses_are_refused() -> None:
    interp = PoseInterpolator(max_gap_s=1.0)
    assert interp.append(0.0, [0, 0, 0], q_yaw(0))
    assert not interp.append(0.0, [0, 0, 0], q_yaw(0))  # repeated stamp
    assert not interp.append(-1.0, [0, 0, 0], q_yaw(0))  # backwards
    assert not interp.append(1.0, [np.nan, 0, 0], q_yaw(0))
    assert not interp.append(1.0, [0, 0, 0], [0, 0, 0, 0])  # zero-norm quaternion
    assert len(interp) == 1


def test_quaternion_sign_flip_takes_the_short_way() -> None:
    interp = PoseInterpolator(max_gap_s=1.0)
    interp.append(0.0, [0, 0, 0], q_yaw(170))
    interp.append(1.0, [0, 0, 0], -q_yaw(-170))  # same rotation family, opposite sign
    yaw = Rotation.from_quat(interp.at(0.5)[1]).as_euler("zyx", degrees=True)[0]
    assert abs(abs(yaw) - 180.0) < 1e-6


def test_forget_before_keeps_the_bracketing_pose() -> None:
    interp = PoseInterpolator(max_gap_s=10.0)
    for t in range(10):
        interp.append(float(t), [t, 0, 0], q_yaw(0))
    interp.forget_before(5.5)
    assert interp.first_stamp == 5.0
    assert np.allclose(interp.at(5.5)[0], [5.5, 0, 0])


def test_slerp_end_points() -> None:
    a, b = q_yaw(0), q_yaw(120)
    assert np.allclose(slerp(a, b, 0.0), a) and np.allclose(np.abs(slerp(a, b, 1.0)), np.abs(b))


def test_camera_projection_round_trip() -> None:
    cam = CameraModel.from_fov(640, 480, 60.0)
    assert cam.fx == pytest.approx(320 / np.tan(np.radians(30)))
    uv = np.array([[10.0, 20.0], [320.0, 240.0], [600.5, 470.25]])
    rays = cam.rays(uv)
    back, in_front = cam.project(rays * 7.0)
    assert np.allclose(back, uv) and in_front.all()
    _, behind = cam.project(np.array([[0.0, 0.0, -1.0]]))
    assert not behind[0]
    assert not CameraModel(K=np.zeros((3, 3)), width=640, height=480).is_valid()


def test_transforms() -> None:
    T = make_transform([1, 2, 3], q_yaw(30))
    pts = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    assert np.allclose(transform_points(invert(T), transform_points(T, pts)), pts)
    assert yaw_of(T[:3, :3]) == pytest.approx(np.radians(30))
    assert wrap_angle(3 * np.pi) == pytest.approx(-np.pi)


def test_slerp_is_one_function_for_one_pair_and_for_many() -> None:
    """The replay's pose interpolation and the gimbal track share it: a pair and a batch agree,
    the angle grows linearly with the fraction, and a tiny angle does not divide by zero."""
    from scipy.spatial.transform import Rotation

    from pbrcli.geometry.se3 import quat_to_matrix

    rng = np.random.default_rng(3)
    q0, q1 = Rotation.random(50, random_state=4).as_quat(), Rotation.random(50, random_state=5).as_quat()
    s = rng.uniform(0, 1, 50)
    batch = slerp(q0, q1, s)
    for k in range(50):
        assert np.allclose(slerp(q0[k], q1[k], s[k]), batch[k], atol=1e-12)
    # angle from q0 is s times the whole angle (the short way)
    whole = (Rotation.from_quat(q0).inv() * Rotation.from_quat(q1)).magnitude()
    part = (Rotation.from_quat(q0).inv() * Rotation.from_quat(batch)).magnitude()
    assert np.allclose(part, s * whole, atol=1e-9)
    tiny = Rotation.from_rotvec([1e-9, 0, 0]).as_quat()
    mid = slerp(np.array([0, 0, 0, 1.0]), tiny, 0.5)
    assert np.all(np.isfinite(mid)) and np.isclose(np.linalg.norm(mid), 1.0)
    # the written-out rotation matrix matches scipy's, batched and single
    assert np.allclose(quat_to_matrix(q0), Rotation.from_quat(q0).as_matrix(), atol=1e-12)
    assert np.allclose(quat_to_matrix(2.0 * q0[0]), Rotation.from_quat(q0[0]).as_matrix(), atol=1e-12)
