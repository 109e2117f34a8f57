"""Ray-cast RGB-D rendering: depth is z-depth, colours interpolate vertex colours, labels name objects."""

from __future__ import annotations

import numpy as np
import pytest

from pbrcli.geometry.camera import CameraModel
from pbrcli.sim.detector import boxes_from_hits, visible_boxes
from pbrcli.sim.render import DISTRACTOR_BASE, RgbdRenderer
from pbrcli.sim.shapes import Mesh, box
from pbrcli.sim.world import KIND_DISTRACTOR, KIND_PBR, KIND_TERRAIN, SceneObject

CAM = CameraModel.from_fov(80, 60, 60.0)
# Optical frame looking straight down from (0, 0, 5): x east, y south, z down.
LOOK_DOWN = np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 5.0], [0, 0, 0, 1]])


def ground(colour: tuple[float, float, float] = (0.5, 0.5, 0.5), half: float = 50.0) -> SceneObject:
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], dtype=float)
    t = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    return SceneObject(KIND_TERRAIN, 0, "terrain", Mesh(v, t, np.tile(colour, (4, 1))))


def block(kind: str, index: int, centre: tuple[float, float], size: float = 1.0) -> SceneObject:
    v, t = box((size, size, size))
    v = v + [centre[0], centre[1], 0.0]
    return SceneObject(kind, index, "rock", Mesh(v, t, np.full((len(v), 3), 0.3)))


def test_depth_is_z_depth_not_range() -> None:
    r = RgbdRenderer([ground()], CAM, depth_min=0.3, depth_max=10.0, depth_noise=0.0)
    f = r.step(LOOK_DOWN, np.random.default_rng(0))
    assert f.depth is not None
    np.testing.assert_allclose(f.depth, 5.0, atol=1e-5)  # a range image would grow towards the corners
    assert np.all(f.labels == 0)


def test_depth_noise_and_range() -> None:
    r = RgbdRenderer([ground()], CAM, depth_min=0.3, depth_max=10.0, depth_noise=0.001)
    d = np.concatenate([r.step(LOOK_DOWN, np.random.default_rng(i)).depth.ravel() for i in range(5)])  # type: ignore[union-attr]
    assert abs(d.mean() - 5.0) < 0.01
    assert 0.015 < d.std() < 0.04  # 0.001 z^2 = 0.025 m, plus the disparity steps
    far = RgbdRenderer([ground()], CAM, depth_min=0.3, depth_max=4.0)
    assert np.all(far.step(LOOK_DOWN, np.random.default_rng(0)).depth == 0.0)  # type: ignore[union-attr]


def test_colours_interpolate_vertex_colours() -> None:
    # A triangle red at (-2, -2), green at (2, -2), blue at (0, 2); seen from above.
    v = np.array([[-2.0, -2.0, 0.0], [2.0, -2.0, 0.0], [0.0, 2.0, 0.0]])
    cols = np.eye(3)
    tri = SceneObject(KIND_TERRAIN, 0, "terrain", Mesh(v, np.array([[0, 1, 2]], np.int32), cols))
    r = RgbdRenderer([tri], CAM, depth_noise=0.0)
    f = r.step(LOOK_DOWN, np.random.default_rng(0))
    assert f.rgb is not None
    # The pixel whose ray hits world (x, y): u = fx x / 5 + cx, v = -fy y / 5 + cy.
    for x, y in [(-1.5, -1.7), (1.5, -1.7), (0.0, 1.5), (0.0, -0.5)]:
        u = int(round(CAM.fx * x / 5 + CAM.cx))
        vv = int(round(-CAM.fy * y / 5 + CAM.cy))
        px, py = (u - CAM.cx) * 5 / CAM.fx, -(vv - CAM.cy) * 5 / CAM.fy  # the exact hit of that pixel
        A = np.array([[v[1, 0] - v[0, 0], v[2, 0] - v[0, 0]], [v[1, 1] - v[0, 1], v[2, 1] - v[0, 1]]])
        b1, b2 = np.linalg.solve(A, [px - v[0, 0], py - v[0, 1]])
        expected = np.array([1 - b1 - b2, b1, b2]) * 255.0
        shade = 0.55 + 0.45 * 0.84 / np.linalg.norm([0.45, 0.3, 0.84])  # flat ground facing up
        np.testing.assert_allclose(f.rgb[vv, u].astype(float), expected * shade, atol=6.0)


def test_labels_and_object_hits_agree() -> None:
    objs = [ground(), block(KIND_PBR, 1, (0.5, 0.5)), block(KIND_DISTRACTOR, 2, (-1.5, 1.0), 0.8)]
    r = RgbdRenderer(objs, CAM)
    lab = r.labels(LOOK_DOWN)
    assert set(np.unique(lab)) == {0, 1, DISTRACTOR_BASE + 2}
    for stride in (1, 2):
        full = visible_boxes(r.labels(LOOK_DOWN, stride), stride, 4)
        sparse = boxes_from_hits(*r.object_hits(LOOK_DOWN, stride), stride, 4)
        assert full[0].keys() == sparse[0].keys() == {1}
        assert full[1].keys() == sparse[1].keys() == {2}
        np.testing.assert_array_equal(full[0][1], sparse[0][1])
    # The PBR block's top (1 m high, 4 m from the camera) spans fx * 1 / 4 pixels.
    b = visible_boxes(lab, 1, 1)[0][1]
    assert b[2] - b[0] == pytest.approx(CAM.fx / 4.0, abs=2.0)


def test_object_behind_the_camera_is_not_seen() -> None:
    objs = [ground(), block(KIND_PBR, 1, (0.0, 0.0))]
    r = RgbdRenderer(objs, CAM)
    up = LOOK_DOWN.copy()
    up[:3, :3] = np.diag([1.0, 1.0, 1.0])  # looking straight up from 5 m
    u, v, lab = r.object_hits(up)
    assert len(lab) == 0


def test_object_reaching_behind_the_camera_is_boxed_from_its_visible_part() -> None:
    # A 2 m block to the right of a camera looking along +y from (0, 0, 1): it starts
    # 1 m behind the camera plane, so its bounding box must be clipped, not dropped.
    objs = [ground(), block(KIND_PBR, 1, (1.5, 0.0), 2.0)]
    r = RgbdRenderer(objs, CAM)
    T = np.eye(4)
    T[:3, :3] = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # columns: x east, y down, z north
    T[:3, 3] = [0.0, 0.0, 1.0]
    full = visible_boxes(r.labels(T), 1, 4)[0]
    sparse = boxes_from_hits(*r.object_hits(T), 1, 4)[0]
    assert full.keys() == sparse.keys() == {1}
    np.testing.assert_array_equal(full[1], sparse[1])
    assert full[1][2] == CAM.width  # it fills the image's right edge
