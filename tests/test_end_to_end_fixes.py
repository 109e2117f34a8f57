"""Regression tests of bugs found running the chain end to end on the simulator's surveys."""

from __future__ import annotations

import numpy as np

from pbrcli.geometry.camera import CameraModel
from pbrcli.reconstruction.rgbd import TsdfIntegrator


def test_a_frame_with_a_few_valid_pixels_between_open3d_samples_integrates_nothing() -> None:
    """blender_field: a mapping frame left with a handful of depth pixels inside the b-cylinder.

    Open3D raised "No block is touched in TSDF volume" and `pbrmap reconstruct`
    ended with an internal error; such a frame now counts as integrating nothing
    and the frames after it fuse as before.
    """
    cam = CameraModel.from_fov(320, 240, 60.0)
    tsdf = TsdfIntegrator(cam, 0.02, 4.0, 0.3, 10.0)
    colour = np.full((240, 320, 3), 128, np.uint8)
    sparse = np.zeros((240, 320), np.float32)
    sparse[1, 1] = 2.0  # one valid pixel, off Open3D's sampling stride
    assert tsdf.step(colour, sparse, np.eye(4)) == 0
    assert tsdf.frames == 0 and len(tsdf.extract()) == 0
    wall = np.full((240, 320), 2.0, np.float32)  # a wall 2 m in front of the camera
    for _ in range(2):  # extraction keeps voxels seen by more than 1.5 frames
        assert tsdf.step(colour, wall, np.eye(4)) == 240 * 320
    cloud = tsdf.extract()
    assert tsdf.frames == 2 and len(cloud) > 1000
    assert abs(float(np.median(cloud.points[:, 2])) - 2.0) < 0.02
