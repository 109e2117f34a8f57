"""TSDF fusion of RGB-D frames with Open3D's tensor ``VoxelBlockGrid``.

Each frame's depth is turned into a truncated signed distance to the observed
surface, ``sdf = clip(d_obs - d_voxel, -tau, tau) / tau`` with truncation
``tau = sdf_trunc_voxels * voxel_size``, and averaged into the voxels near the
surface with weight 1 per observation; colour is averaged the same way. The
surface is extracted as the zero crossing of the averaged TSDF where the
accumulated weight is at least ``weight_threshold`` observations.

The legacy ``ScalableTSDFVolume`` of Open3D 0.20 extracts nothing: only the
tensor grid is used, with float32 depth (metres, ``depth_scale = 1``) and
float32 colour in [0, 1], the combination its kernels support.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import invert
from pbrcli.io.clouds import Cloud
from pbrcli.reconstruction.clean import BCylinder

FloatArray = NDArray[np.float64]


def to_tensor(array: NDArray[Any]) -> Any:
    """An Open3D tensor sharing (or copying) a numpy array (its stubs type only the 3-argument form)."""
    import open3d.core as o3c

    return o3c.Tensor(array)  # type: ignore[call-overload]


def clean_depth(depth: NDArray[np.floating], depth_min: float, depth_max: float) -> NDArray[np.float32]:
    """Depth (H, W) in metres with NaN, inf and values outside [depth_min, depth_max] set to 0 (no depth)."""
    d = np.asarray(depth, dtype=np.float32)
    ok = np.isfinite(d) & (d >= depth_min) & (d <= depth_max)
    return np.ascontiguousarray(np.where(ok, d, np.float32(0.0)))


def open3d_intrinsics(camera: CameraModel) -> FloatArray:
    """K as Open3D's TSDF kernels need it: principal point moved by +0.5 px.

    The kernels look a projected voxel up at pixel ``int(u)`` (truncation),
    not ``round(u)``; with pixel centres at integer coordinates (ROS
    convention) that samples half a pixel off and biases an oblique surface
    by millimetres (measured: -2.3 mm on ground seen from 1.5 m, -6.5 mm at
    45 degrees from 3 m). Shifting the principal point by half a pixel makes
    ``int(u + 0.5)`` the nearest pixel; measured bias after the shift: 0.
    """
    K = np.asarray(camera.K, dtype=np.float64).copy()
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    return K


class TsdfIntegrator:
    """Fuses RGB-D frames into a voxel TSDF; :meth:`step` adds one frame, :meth:`extract` gives the surface.

    Parameters
    ----------
    camera : CameraModel
        Pinhole intrinsics shared by colour and depth (registered depth).
    voxel_size : float
        Voxel edge (m).
    sdf_trunc_voxels : float
        Truncation distance in voxels.
    depth_min, depth_max : float
        Depth range integrated (m); depth outside it is ignored.
    block_resolution : int
        Voxels per block edge (16: blocks of 16^3 voxels).
    block_count : int
        Initial capacity of the block hash map (it grows when needed).
    region : BCylinder, optional
        Only depth pixels whose surface point lies in this cylinder (enlarged
        by the truncation distance) are integrated: the target's
        surroundings are not reconstructed at 1 cm only to be cropped away
        (measured on the simulator's pass: 1.25 s a frame without, see
        docs/reconstruction.md).
    """

    def __init__(self, camera: CameraModel, voxel_size: float, sdf_trunc_voxels: float,
                 depth_min: float, depth_max: float, block_resolution: int = 16,
                 block_count: int = 20000, region: BCylinder | None = None) -> None:
        import open3d as o3d
        import open3d.core as o3c

        self._o3d, self._o3c = o3d, o3c
        self.camera = camera
        self.voxel_size = float(voxel_size)
        self.trunc = float(sdf_trunc_voxels)
        self.depth_min, self.depth_max = float(depth_min), float(depth_max)
        self._K = to_tensor(open3d_intrinsics(camera))
        self._vbg = o3d.t.geometry.VoxelBlockGrid(
            ("tsdf", "weight", "color"), (o3c.float32, o3c.float32, o3c.float32),
            [o3c.SizeVector([1]), o3c.SizeVector([1]), o3c.SizeVector([3])], self.voxel_size, block_resolution, block_count, o3c.Device("CPU:0"))
        self.frames = 0
        self.region = None if region is None else region.enlarged(self.trunc * self.voxel_size)
        self._rays: FloatArray | None = None
        if region is not None:
            u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
            self._rays = camera.rays(np.stack([u.ravel(), v.ravel()], axis=1).astype(float))

    def step(self, color: NDArray[np.uint8], depth: NDArray[np.floating], T_w_c: FloatArray) -> int:
        """Integrate one frame: colour (H, W, 3) uint8 RGB, depth (H, W) metres, camera-to-world pose.

        Returns the number of valid depth pixels used (0: nothing integrated).
        """
        o3d = self._o3d
        d = clean_depth(depth, self.depth_min, self.depth_max)
        if self.region is not None and self._rays is not None and d.shape == (self.camera.height, self.camera.width):
            T = np.asarray(T_w_c, dtype=np.float64)
            # World point of each pixel: R (ray * depth) + t, with rays of unit z.
            pw = (self._rays * d.reshape(-1, 1)) @ T[:3, :3].T + T[:3, 3]
            d = np.where(self.region.contains(pw).reshape(d.shape), d, np.float32(0.0))
        valid = int(np.count_nonzero(d))
        if valid == 0:
            return 0
        c = np.ascontiguousarray(np.asarray(color, dtype=np.float32) * np.float32(1.0 / 255.0))
        di, ci = o3d.t.geometry.Image(to_tensor(d)), o3d.t.geometry.Image(to_tensor(c))
        # Open3D wants the extrinsic world-to-camera.
        E = to_tensor(invert(np.asarray(T_w_c, dtype=np.float64)))
        try:
            blocks = self._vbg.compute_unique_block_coordinates(di, self._K, E, 1.0, self.depth_max, self.trunc)
        except RuntimeError as exc:
            # Open3D looks for the blocks to touch on a pixel stride: a frame whose few valid
            # pixels (the b-cylinder mask can leave a handful) all fall between samples touches
            # none and Open3D raises instead of integrating nothing.
            if "No block is touched" not in str(exc):
                raise
            return 0
        self._vbg.integrate(blocks, di, ci, self._K, self._K, E, 1.0, self.depth_max, self.trunc)
        self.frames += 1
        return valid

    def extract(self, weight_threshold: float = 1.5) -> Cloud:
        """The fused surface as a coloured cloud (points on the TSDF zero crossing, world frame)."""
        if self.frames == 0:
            return Cloud(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint8))
        pcd = self._vbg.extract_point_cloud(weight_threshold)
        if "positions" not in pcd.point or pcd.point.positions.shape[0] == 0:
            return Cloud(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint8))
        pts = pcd.point.positions.numpy().astype(np.float64)
        col = np.clip(np.rint(pcd.point.colors.numpy() * 255.0), 0, 255).astype(np.uint8)
        return Cloud(pts, col)
