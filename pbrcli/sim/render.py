"""RGB-D rendering of the simulated world by ray casting (Open3D's RaycastingScene).

One ray per pixel, ``d_c = K^-1 [u, v, 1]`` in the optical frame (x right, y
down, z forward), moved to the world by ``T_w_c``. Because ``d_c`` has unit
z, the hit distance ``t`` along it *is* the depth ``z`` of a depth camera.

- Colour: the hit triangle's vertex colours interpolated with the hit's
  barycentric coordinates, ``c = (1 - b1 - b2) c0 + b1 c1 + b2 c2``, times a
  Lambert shade ``0.55 + 0.45 max(0, n . s)`` for a fixed sun ``s``, plus
  sensor noise (std 1.5 of 255).
- Depth: ``z + N(0, (k z^2)^2)`` (the structured-light error grows with
  the square of the range), quantised as a disparity camera does
  (``z_q = c / round(c / z)``, ``c = 1 / (2k)``: steps of ``2 k z^2``), kept
  only in ``[depth_min, depth_max]``; 0 elsewhere (no depth), as 16UC1 /
  32FC1 depth images mean it.
- Labels: the object hit by each pixel: -1 nothing, 0 terrain, ``k`` the
  k-th PBR (rock or pedestal), ``DISTRACTOR_BASE + j`` the j-th distractor.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.geometry.camera import CameraModel
from pbrcli.sim.world import KIND_DISTRACTOR, KIND_PBR, SceneObject

FloatArray = NDArray[np.float64]

DISTRACTOR_BASE = 1000
SUN = np.array([0.45, 0.3, 0.84]) / np.linalg.norm([0.45, 0.3, 0.84])
SKY = np.array([150.0, 180.0, 220.0])


@dataclass(frozen=True)
class RgbdFrame:
    """One rendered view: ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float32 m (0 = none), ``labels`` (H, W) int32."""

    rgb: NDArray[np.uint8] | None
    depth: NDArray[np.float32] | None
    labels: NDArray[np.int32]


NEAR = 0.05  # m: the near plane that object bounding boxes are clipped to
# The 12 edges of a box whose corners are indexed i * 4 + j * 2 + k over (x, y, z) in {lo, hi}.
_BOX_EDGES = np.array([(a, a | bit) for a in range(8) for bit in (1, 2, 4) if not a & bit])


def _clip_box_to_near_plane(corners: FloatArray, near: float) -> FloatArray:
    """Vertices of (box corners (8, 3) in the optical frame) cut by the half-space z >= ``near``.

    A box cut by a plane is the convex hull of its corners in front and of
    the points where its edges cross the plane, so projecting those bounds
    the part of the box the camera can see.
    """
    z = corners[:, 2]
    front = corners[z >= near]
    a, b = corners[_BOX_EDGES[:, 0]], corners[_BOX_EDGES[:, 1]]
    za, zb = a[:, 2], b[:, 2]
    cross = (za - near) * (zb - near) < 0
    if not np.any(cross):
        return np.asarray(front)
    f = ((near - za[cross]) / (zb[cross] - za[cross]))[:, None]
    return np.vstack([front, a[cross] + f * (b[cross] - a[cross])])


def _rotate(points: NDArray[Any], R: FloatArray) -> NDArray[np.float32]:
    """``points @ R.T`` for (N, 3) points in float32.

    einsum, not ``@``: numpy hands (N, 3) x (3, 3) products to BLAS, whose
    threads cost ten times the arithmetic on a busy machine.
    """
    return np.einsum("nj,ij->ni", points.astype(np.float32, copy=False), R.astype(np.float32))


def _tensor(array: NDArray[Any]) -> Any:
    import open3d as o3d

    return o3d.core.Tensor(array)  # type: ignore[call-overload]


def object_label(obj: SceneObject) -> int:
    """The label of an object in a label image (see the module docstring)."""
    if obj.kind == KIND_PBR:
        return obj.index
    if obj.kind == KIND_DISTRACTOR:
        return DISTRACTOR_BASE + obj.index
    return 0


class RgbdRenderer:
    """Ray-casting RGB-D camera over a fixed set of meshes.

    ``camera`` gives K and the image size; depth is kept in ``[depth_min,
    depth_max]`` m with noise std ``depth_noise * z^2``; ``noise_rng`` draws
    the colour sensor noise bank. Label methods take a ``stride``: one ray
    per ``stride x stride`` pixel block.
    """

    def __init__(self, objects: Sequence[SceneObject], camera: CameraModel, depth_min: float = 0.3,
                 depth_max: float = 10.0, depth_noise: float = 0.001,
                 noise_rng: np.random.Generator | None = None) -> None:
        import open3d as o3d

        self.camera = camera
        self.depth_min, self.depth_max, self.depth_noise = depth_min, depth_max, depth_noise
        self._scene = o3d.t.geometry.RaycastingScene()
        face_colors: list[NDArray[np.uint8]] = []
        labels: list[int] = []
        offsets: list[int] = []
        n = 0
        for obj in objects:
            gid = self._scene.add_triangles(_tensor(obj.mesh.vertices.astype(np.float32)),
                                            _tensor(obj.mesh.triangles.astype(np.uint32)))
            assert gid == len(offsets)  # geometry ids count up from 0
            offsets.append(n)
            face_colors.append(np.round(obj.mesh.colors[obj.mesh.triangles] * 255.0).astype(np.uint8))
            labels.append(object_label(obj))
            n += len(obj.mesh.triangles)
        boxes: dict[int, FloatArray] = {}
        for obj in objects:
            lab = object_label(obj)
            if lab > 0:
                lo, hi = obj.mesh.vertices.min(axis=0), obj.mesh.vertices.max(axis=0)
                if lab in boxes:
                    lo, hi = np.minimum(lo, boxes[lab][0]), np.maximum(hi, boxes[lab][1])
                boxes[lab] = np.stack([lo, hi])
        self._aabb_labels = np.array(sorted(boxes), dtype=np.int32)
        # (L, 8, 3) corners of each object's axis-aligned bounding box
        self._aabb_corners = np.array([[[b[i, 0], b[j, 1], b[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)]
                                       for b in (boxes[lab] for lab in self._aabb_labels)]).reshape(-1, 8, 3)
        # (F, 3 vertices, 3 channels) uint8: a quarter of the memory traffic of float32 per pixel gather
        self._face_colors = np.concatenate(face_colors)
        # Sensor noise is drawn once (std 1.5 of 255) and read at a random offset per frame:
        # fresh normals for every pixel cost more than the ray casting.
        n_px = camera.width * camera.height * 3
        self._noise = (noise_rng if noise_rng is not None else np.random.default_rng(0)).standard_normal(
            2 * n_px, dtype=np.float32) * np.float32(1.5)
        self._offsets = np.asarray(offsets + [n], dtype=np.int64)
        self._labels = np.asarray(labels + [-1], dtype=np.int32)
        self._rays_cache: dict[int, NDArray[np.float32]] = {}

    def _camera_rays(self, stride: int) -> NDArray[np.float32]:
        if stride not in self._rays_cache:
            w, h = self.camera.width, self.camera.height
            u = np.arange(0, w, stride) + (stride - 1) / 2.0
            v = np.arange(0, h, stride) + (stride - 1) / 2.0
            uu, vv = np.meshgrid(u, v)
            self._rays_cache[stride] = self.camera.rays(np.column_stack([uu.ravel(), vv.ravel()])).astype(np.float32)
        return self._rays_cache[stride]

    def _cast(self, T_w_c: FloatArray, stride: int) -> tuple[dict[str, Any], int, int]:

        d = _rotate(self._camera_rays(stride), T_w_c[:3, :3])
        o = np.broadcast_to(T_w_c[:3, 3].astype(np.float32), d.shape)
        out = self._scene.cast_rays(_tensor(np.concatenate([o, d], axis=1)))
        h = len(range(0, self.camera.height, stride))
        w = len(range(0, self.camera.width, stride))
        return out, h, w

    def distance(self, origin: FloatArray, direction: FloatArray) -> float:
        """Distance (m) from ``origin`` (3,) along the unit ``direction`` (3,) to the scene; inf if nothing."""
        ray = np.concatenate([np.asarray(origin, dtype=np.float32).reshape(3),
                              np.asarray(direction, dtype=np.float32).reshape(3)])[None, :]
        return float(self._scene.cast_rays(_tensor(ray))["t_hit"].numpy()[0])

    def object_hits(self, T_w_c: FloatArray, stride: int = 1) -> tuple[NDArray[np.int64], NDArray[np.int64],
                                                                         NDArray[np.int32]]:
        """Pixels (u, v: column and row indices on the ``stride`` grid) that see a PBR or distractor, and its label.

        Only the rays inside each object's projected bounding box (clipped to
        the near plane) are cast, which is what makes a detector model at
        10 Hz cheap; occlusion by anything is still exact, as every ray sees
        the whole scene.
        """

        w = len(range(0, self.camera.width, stride))
        h = len(range(0, self.camera.height, stride))
        if len(self._aabb_labels) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int32)
        T_c_w_R = T_w_c[:3, :3].T
        pc = np.einsum("lkj,ij->lki", self._aabb_corners - T_w_c[:3, 3], T_c_w_R)  # (L, 8, 3) optical frame
        uu: list[NDArray[np.int64]] = []
        vv: list[NDArray[np.int64]] = []
        for corners in pc:
            front = _clip_box_to_near_plane(corners, NEAR)
            if len(front) == 0:
                continue
            uv, _ = self.camera.project(front)
            c0 = max(0, int(np.floor(uv[:, 0].min() / stride)))
            c1 = min(w - 1, int(np.ceil(uv[:, 0].max() / stride)))
            r0 = max(0, int(np.floor(uv[:, 1].min() / stride)))
            r1 = min(h - 1, int(np.ceil(uv[:, 1].max() / stride)))
            if c0 > c1 or r0 > r1:
                continue
            cc, rr = np.meshgrid(np.arange(c0, c1 + 1), np.arange(r0, r1 + 1))
            uu.append(cc.ravel())
            vv.append(rr.ravel())
        if not uu:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int32)
        flat = np.unique(np.concatenate(vv) * w + np.concatenate(uu))  # overlapping boxes: cast once
        u, v = flat % w, flat // w
        d = _rotate(self._camera_rays(stride).reshape(h, w, 3)[v, u], T_w_c[:3, :3])
        o = np.broadcast_to(T_w_c[:3, 3].astype(np.float32), d.shape)
        out = self._scene.cast_rays(_tensor(np.concatenate([o, d], axis=1)))
        gid = out["geometry_ids"].numpy().astype(np.int64)
        lab = self._labels[np.where(gid >= len(self._offsets) - 1, len(self._labels) - 1, gid)]
        keep = lab > 0
        return u[keep], v[keep], lab[keep]

    def labels(self, T_w_c: FloatArray, stride: int = 1) -> NDArray[np.int32]:
        """The label image (H/stride, W/stride) int32 of the camera at pose ``T_w_c`` (4x4, optical to world)."""
        out, h, w = self._cast(T_w_c, stride)
        gid = out["geometry_ids"].numpy().astype(np.int64)
        gid = np.where(gid >= len(self._offsets) - 1, len(self._labels) - 1, gid)  # INVALID_ID -> nothing
        return np.asarray(self._labels[gid].reshape(h, w))

    def step(self, T_w_c: FloatArray, rng: np.random.Generator) -> RgbdFrame:
        """Render colour, depth and labels of the camera at pose ``T_w_c`` (4x4, optical to world)."""
        out, h, w = self._cast(T_w_c, 1)
        gid = out["geometry_ids"].numpy().astype(np.int64)
        hit = gid < len(self._offsets) - 1
        t = out["t_hit"].numpy()
        labels = self._labels[np.where(hit, gid, len(self._labels) - 1)]
        rgb = np.empty((len(gid), 3), dtype=np.float32)
        rgb[:] = SKY.astype(np.float32)
        g = gid[hit]
        face = self._offsets[g] + out["primitive_ids"].numpy()[hit].astype(np.int64)
        uv = out["primitive_uvs"].numpy()[hit]
        bary = np.column_stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]]).astype(np.float32)
        colour = np.einsum("nk,nkc->nc", bary, self._face_colors[face].astype(np.float32))
        normal = out["primitive_normals"].numpy()[hit]
        sun = SUN.astype(np.float32)
        cos_sun = np.abs(normal[:, 0] * sun[0] + normal[:, 1] * sun[1] + normal[:, 2] * sun[2])
        cos_sun /= np.maximum(np.sqrt(np.einsum("ni,ni->n", normal, normal)), 1e-12)
        rgb[hit] = colour * (0.55 + 0.45 * np.minimum(cos_sun, 1.0))[:, None]
        start = int(rng.integers(0, rgb.size + 1))
        rgb += self._noise[start:start + rgb.size].reshape(rgb.shape)
        z = np.where(hit, t, np.float32(0.0)).astype(np.float32)
        z += rng.standard_normal(z.shape, dtype=np.float32) * np.float32(self.depth_noise) * z * z
        if self.depth_noise > 0:
            # A stereo / structured-light camera measures disparity D = c / z in whole steps:
            # depth comes in steps of z^2 / c, here twice the noise std.
            c = np.float32(1.0 / (2.0 * self.depth_noise))
            z = np.where(z > 0, c / np.maximum(np.round(c / np.maximum(z, 1e-6)), 1.0), 0.0).astype(np.float32)
        valid = hit & (z >= self.depth_min) & (z <= self.depth_max)
        depth = np.where(valid, z, np.float32(0.0)).astype(np.float32)
        return RgbdFrame(rgb=np.clip(rgb, 0, 255).astype(np.uint8).reshape(h, w, 3),
                         depth=depth.reshape(h, w), labels=labels.reshape(h, w).astype(np.int32))
