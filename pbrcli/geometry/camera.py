"""The pinhole camera model (with optional plumb-bob distortion).

Pixel coordinates ``(u, v)`` have their origin at the top-left corner of the
top-left pixel's centre, as in ROS CameraInfo: ``u = fx * x / z + cx``,
``v = fy * y / z + cy`` for a point ``(x, y, z)`` in the optical frame
(x right, y down, z forward), metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics of one camera: ``K`` (3x3), plumb-bob ``distortion`` (k1, k2, t1, t2, k3), image size in px."""

    K: FloatArray
    width: int
    height: int
    distortion: FloatArray = field(default_factory=lambda: np.zeros(5))
    frame_id: str = ""

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> CameraModel:
        """A distortion-free camera with square pixels and the given horizontal field of view."""
        fx = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
        K = np.array([[fx, 0.0, (width - 1) / 2.0], [0.0, fx, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
        return cls(K=K, width=width, height=height)

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(np.asarray(self.distortion) != 0.0))

    @property
    def vfov(self) -> float:
        """Vertical field of view (rad)."""
        return float(2.0 * np.arctan2(self.height / 2.0, self.fy))

    def is_valid(self) -> bool:
        """True when focal lengths are positive and finite and the size is positive."""
        K = np.asarray(self.K, dtype=float)
        return bool(
            K.shape == (3, 3) and np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0
            and self.width > 0 and self.height > 0)

    def project(self, points_c: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Project (N, 3) optical-frame points (m) to (N, 2) pixels; also return ``z > 0``.

        Distortion is ignored: boxes are undistorted before they are used, so
        projection happens in the undistorted image.
        """
        z = points_c[:, 2]
        in_front = z > 1e-9
        safe = np.where(in_front, z, 1.0)
        u = self.K[0, 0] * points_c[:, 0] / safe + self.K[0, 2]
        v = self.K[1, 1] * points_c[:, 1] / safe + self.K[1, 2]
        return np.stack([u, v], axis=1), in_front

    def rays(self, uv: FloatArray) -> FloatArray:
        """Back-project (N, 2) undistorted pixels to rays ``K^-1 [u, v, 1]`` (z = 1)."""
        x = (uv[:, 0] - self.K[0, 2]) / self.K[0, 0]
        y = (uv[:, 1] - self.K[1, 2]) / self.K[1, 1]
        return np.stack([x, y, np.ones_like(x)], axis=1)

    def undistort_pixels(self, uv: FloatArray) -> FloatArray:
        """Remove lens distortion from (N, 2) pixel coordinates (identity without distortion)."""
        if not self.has_distortion or len(uv) == 0:
            return np.asarray(uv, dtype=float)
        import cv2

        pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        out = cv2.undistortPoints(pts, self.K, np.asarray(self.distortion, dtype=np.float64), P=self.K)
        return np.asarray(out.reshape(-1, 2), dtype=float)
