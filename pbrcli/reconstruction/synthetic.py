"""A small synthetic RGB-D scene for tests and benchmarks of the reconstruction.

A rock (an ellipsoid sunk into the ground, so that it has a base contact) on a
flat textured ground at z = 0, rendered by ray casting (Open3D
``RaycastingScene``) from circles of cameras that look at the rock, as a
mapping pass would. Every triangle has its own random colour so that image
features and photometric odometry have something to hold on to.

This is a stand-in until the simulator (:mod:`pbrcli.sim`) provides its own
renderer; it is deterministic for a given generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pbrcli.geometry.camera import CameraModel
from pbrcli.reconstruction.rgbd import to_tensor

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SyntheticScene:
    """Triangle mesh of the scene: ``vertices`` (V, 3) m, ``triangles`` (F, 3), ``colors`` (F, 3) uint8.

    ``rock_triangles`` marks the rock's faces; ``rock_centre`` and
    ``rock_radii`` describe the ellipsoid; the ground is the plane z = 0.
    """

    vertices: FloatArray
    triangles: NDArray[np.int32]
    colors: NDArray[np.uint8]
    rock_triangles: NDArray[np.bool_]
    rock_centre: FloatArray
    rock_radii: FloatArray


def make_scene(rng: np.random.Generator, radii: tuple[float, float, float] = (0.6, 0.45, 0.5),
               sink: float = 0.2, ground_half: float = 4.0) -> SyntheticScene:
    """An ellipsoid rock of semi-axes ``radii`` (m) whose centre is ``radii[2] - sink`` above z = 0.

    The ground is a square of half side ``ground_half`` (m), split into 5 cm
    cells; the rock is a subdivided sphere scaled to the ellipsoid.
    """
    import open3d as o3d

    sphere = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=60)
    rv = np.asarray(sphere.vertices) * np.asarray(radii)
    centre = np.array([0.0, 0.0, radii[2] - sink])
    rv = rv + centre
    rt = np.asarray(sphere.triangles, dtype=np.int32)

    n = int(round(2 * ground_half / 0.05))
    g = np.linspace(-ground_half, ground_half, n + 1)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    gv = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    idx = np.arange((n + 1) * (n + 1)).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    gt = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.int32)

    vertices = np.concatenate([rv, gv])
    triangles = np.concatenate([rt, gt + len(rv)]).astype(np.int32)
    rock = np.zeros(len(triangles), dtype=bool)
    rock[: len(rt)] = True
    # Rock greyish-brown, ground sandier; per-face jitter gives texture.
    base = np.where(rock[:, None], np.array([140, 120, 100]), np.array([190, 170, 120]))
    jitter = rng.integers(-60, 61, size=(len(triangles), 3))
    colors = np.clip(base + jitter, 0, 255).astype(np.uint8)
    return SyntheticScene(vertices, triangles, colors, rock, centre, np.asarray(radii, dtype=float))


def look_at(position: FloatArray, target: FloatArray) -> FloatArray:
    """Camera-to-world ``T_w_c`` (optical frame: x right, y down, z forward) at ``position`` looking at ``target``."""
    z = np.asarray(target, float) - np.asarray(position, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, position
    return T


def circle_poses(centre: FloatArray, radius: float, heights: tuple[float, ...], n_per_circle: int,
                 look_at_z: float) -> FloatArray:
    """(N, 4, 4) camera poses on horizontal circles around ``centre`` (x, y), looking at its axis at ``look_at_z``."""
    poses = []
    for h in heights:
        for a in np.linspace(0.0, 2 * np.pi, n_per_circle, endpoint=False):
            p = np.array([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), h])
            poses.append(look_at(p, np.array([centre[0], centre[1], look_at_z])))
    return np.asarray(poses)


class Renderer:
    """Ray-casting RGB-D renderer of a :class:`SyntheticScene` through a pinhole camera.

    ``render(T_w_c)`` returns colour (H, W, 3) uint8 RGB and depth (H, W)
    float32 metres along the optical axis (0 where no surface was hit).
    """

    def __init__(self, scene: SyntheticScene, camera: CameraModel) -> None:
        import open3d as o3d


        self.camera = camera
        self.scene = scene
        self._rc = o3d.t.geometry.RaycastingScene()
        self._rc.add_triangles(to_tensor(scene.vertices.astype(np.float32)),
                               to_tensor(scene.triangles.astype(np.uint32)))
        u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
        uv = np.stack([u.ravel(), v.ravel()], axis=1).astype(float)
        self._rays_c = camera.rays(uv)  # (HW, 3), z = 1

    def render(self, T_w_c: FloatArray) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """Colour and depth seen from camera pose ``T_w_c``."""
        d_w = self._rays_c @ T_w_c[:3, :3].T
        o_w = np.broadcast_to(T_w_c[:3, 3], d_w.shape)
        rays = np.concatenate([o_w, d_w], axis=1).astype(np.float32)
        ans = self._rc.cast_rays(to_tensor(rays))
        t_hit = ans["t_hit"].numpy()
        prim = ans["primitive_ids"].numpy()
        hit = np.isfinite(t_hit)
        h, w = self.camera.height, self.camera.width
        # Rays have unit z in the camera frame, so the ray parameter is the depth.
        depth = np.where(hit, t_hit, 0.0).astype(np.float32).reshape(h, w)
        colour = np.zeros((h * w, 3), dtype=np.uint8)
        colour[hit] = self.scene.colors[prim[hit]]
        return colour.reshape(h, w, 3), depth


def smooth_pose_error(n: int, rng: np.random.Generator, translation_std: float = 0.2,
                      rotation_std_deg: float = 0.5) -> FloatArray:
    """(n, 4, 4) smooth pose errors: a constant offset plus one slow sinusoid per axis.

    The translation error has about ``translation_std`` metres per axis, the
    rotation error about ``rotation_std_deg`` degrees; both vary smoothly over
    the n frames, as a flight controller's drift does over one pass.
    """
    from scipy.spatial.transform import Rotation

    s = np.linspace(0.0, 1.0, n)[:, None]
    off = rng.normal(0, translation_std / np.sqrt(2), 3)
    amp = rng.normal(0, translation_std / np.sqrt(2), 3)
    ph = rng.uniform(0, 2 * np.pi, 3)
    trans = off + amp * np.sin(2 * np.pi * s + ph)
    rot_amp = rng.normal(0, np.radians(rotation_std_deg), 3)
    rph = rng.uniform(0, 2 * np.pi, 3)
    rotvec = rot_amp * np.sin(2 * np.pi * s + rph)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:, :3, 3] = trans
    return T


def perturb(T_w_c: FloatArray, error: FloatArray) -> FloatArray:
    """Logged poses: the true camera poses with a world-frame error applied, ``E @ T_w_c``
    (rotation about the camera centre, so the error's translation is the position error)."""
    out = np.empty_like(T_w_c)
    for i in range(len(T_w_c)):
        T = T_w_c[i].copy()
        T[:3, :3] = error[i, :3, :3] @ T[:3, :3]
        T[:3, 3] = T[:3, 3] + error[i, :3, 3]
        out[i] = T
    return out


__all__ = ["SyntheticScene", "make_scene", "look_at", "circle_poses", "Renderer",
           "smooth_pose_error", "perturb"]
