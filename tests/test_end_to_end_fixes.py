"""Regression tests of bugs found running the chain end to end on the simulator's surveys."""

from __future__ import annotations

import numpy as np

from pbrcli.geometry.camera import CameraModel
from pbrcli.reconstruction.rgbd import TsdfIntegrator
from pbrcli.reconstruction.synthetic import Renderer, circle_poses, make_scene


def test_a_frame_with_a_few_valid_pixels_between_open3d_samples_integrates_nothing() -> None:
    """blender_field: a mapping frame left with a handful of depth pixels inside the b-cylinder.

    Open3D raised "No block is touched in TSDF volume" and `pbrmap reconstruct`
    ended with an internal error; such a frame now counts as integrating nothing
    and the frames after it fuse as before.
    """
    cam = CameraModel.from_fov(160, 120, 70)
    scene = make_scene(np.random.default_rng(0))
    poses = circle_poses(np.zeros(2), 2.1, (1.2, 2.0), 12, 0.3)
    renderer = Renderer(scene, cam)
    frames = [renderer.render(T) for T in poses]
    tsdf = TsdfIntegrator(cam, 0.02, 4.0, 0.3, 4.0)
    sparse = np.zeros((120, 160), np.float32)
    sparse[1, 1] = 2.0  # one valid pixel, off Open3D's sampling stride
    assert tsdf.step(frames[0][0], sparse, poses[0]) == 0
    assert tsdf.frames == 0 and len(tsdf.extract()) == 0
    for (c, d), T in zip(frames, poses, strict=True):
        assert tsdf.step(c, d, T) > 0
    assert tsdf.frames == len(frames) and len(tsdf.extract()) > 10000
