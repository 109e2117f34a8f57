"""Rigid transforms as 4x4 matrices, and quaternion helpers.

Quaternions are ``(x, y, z, w)`` as in ROS. ``T_a_b`` maps points from frame
b to frame a: ``p_a = T_a_b @ p_b``. All functions are vectorised over
leading axes where it matters.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

FloatArray = NDArray[np.float64]


def quat_to_matrix(q_xyzw: ArrayLike) -> FloatArray:
    """Rotation matrix (3x3, or Nx3x3) of quaternion(s) x, y, z, w, normalised here.

    ``R = I + 2 w [v]x + 2 [v]x^2`` with ``v = (x, y, z)``, written out: it runs
    for every frame of a replay, where scipy's ``Rotation`` costs more to build
    than the product itself.
    """
    q = np.asarray(q_xyzw, dtype=float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: ArrayLike) -> FloatArray:
    """Unit quaternion(s) x, y, z, w of rotation matrix (matrices), w >= 0."""
    q = np.asarray(Rotation.from_matrix(np.asarray(R, dtype=float)).as_quat(), dtype=float)
    return np.where(q[..., 3:4] < 0, -q, q)


def make_transform(translation: ArrayLike, q_xyzw: ArrayLike) -> FloatArray:
    """4x4 transform from a translation (m) and a quaternion x, y, z, w."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(q_xyzw)
    T[:3, 3] = np.asarray(translation, dtype=float)
    return T


def invert(T: FloatArray) -> FloatArray:
    """Inverse of a rigid 4x4 transform: ``[R^T, -R^T t]``."""
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def transform_points(T: FloatArray, points: FloatArray) -> FloatArray:
    """Apply a 4x4 transform to an (N, 3) array of points."""
    return np.asarray(points @ T[:3, :3].T + T[:3, 3], dtype=float)


def yaw_of(R: FloatArray) -> float:
    """Heading (rad) of a body rotation: the angle of its x axis in the world x-y plane."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def yaw_of_camera(R_w_c: FloatArray) -> float:
    """Heading (rad) of an optical-frame camera: the angle of its viewing (z) axis in the x-y plane."""
    return float(np.arctan2(R_w_c[1, 2], R_w_c[0, 2]))


def wrap_angle(a: ArrayLike) -> FloatArray:
    """Angles wrapped to [-pi, pi)."""
    return np.asarray((np.asarray(a, dtype=float) + np.pi) % (2 * np.pi) - np.pi)
