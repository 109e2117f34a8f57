"""The camera mount over time: MountTrack, the /tf chain, and replay / reconstruction using it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import replay_synth as rs

from pbrcli.config import Config
from pbrcli.data import Detections, PoseStamped, Transform
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.mount import (
    MountTrack,
    chain_mount,
    gimbal_mount,
    invert_track,
)
from pbrcli.geometry.se3 import make_transform, matrix_to_quat
from pbrcli.io.logs import open_log
from pbrcli.io.messages import to_transforms
from pbrcli.io.roles import find_roles
from pbrcli.io.tf import read_mount
from pbrcli.pipeline.frames import FrameAssembler
from pbrcli.reconstruction.frames import CameraPoses

CFG = Config()
T0_MOUNT = make_transform(CFG.camera.extrinsic_translation, CFG.camera.extrinsic_quaternion)
D0 = math.radians(CFG.camera.depression_deg)


def _gimbal(deg: float) -> np.ndarray:
    return gimbal_mount(T0_MOUNT, D0, np.array([math.radians(deg)]))[0]


def test_gimbal_mount_pitches_the_optical_axis() -> None:
    for deg in (60.0, 45.0, 15.0, -10.0):
        T = _gimbal(deg)
        axis = T[:3, :3] @ np.array([0.0, 0.0, 1.0])  # optical axis in the body frame (FLU)
        assert math.degrees(math.asin(-axis[2])) == pytest.approx(deg, abs=1e-5)  # the configured quaternion has 7 digits
        assert axis[1] == pytest.approx(0.0, abs=1e-6) and axis[0] > 0  # still straight ahead
        assert np.allclose(T[:3, 3], CFG.camera.extrinsic_translation)
    assert np.allclose(_gimbal(60.0), T0_MOUNT)


def test_track_interpolates_slerp_and_holds_outside() -> None:
    track = MountTrack([10.0, 12.0], np.stack([_gimbal(60.0), _gimbal(20.0)]))
    # about one axis slerp is linear in the angle: half way is 40 deg
    assert np.allclose(track.at([11.0])[0], _gimbal(40.0), atol=1e-12)
    assert np.allclose(track.at([10.5])[0], _gimbal(50.0), atol=1e-12)
    assert track.held == 0
    out = track.at([5.0, 13.0, 11.0])
    assert np.allclose(out[0], _gimbal(60.0)) and np.allclose(out[1], _gimbal(20.0))
    assert track.held == 2
    assert np.degrees(track.depression([10.0, 11.0, 12.0])) == pytest.approx([60, 40, 20])
    assert not track.is_static and MountTrack.constant(T0_MOUNT).is_static
    again = MountTrack.from_array(track.to_array())
    assert np.allclose(again.at([10.3, 11.7]), track.at([10.3, 11.7]), atol=1e-12)


def test_chain_composes_static_and_dynamic_edges_both_ways() -> None:
    # base_link -> gimbal (moving), camera -> gimbal stored child-to-parent (inverted on the walk)
    joint = MountTrack([0.0, 1.0], np.stack([_gimbal(60.0), _gimbal(30.0)]))
    static_gc = MountTrack.constant(np.eye(4))
    edges = [("base_link", "gimbal", joint), ("cam", "gimbal", invert_track(static_gc)),
             ("map", "base_link", MountTrack([0.0, 1.0], np.stack([np.eye(4), make_transform([5, 0, 0], [0, 0, 0, 1])])))]
    found = chain_mount(edges, ["base_link"], "cam")
    assert found is not None
    track, body, dynamic = found
    assert body == "base_link" and dynamic
    assert np.allclose(track.at([0.5])[0], _gimbal(45.0), atol=1e-12)
    assert chain_mount(edges, ["fcu"], "cam") is None
    # all static: not dynamic
    found = chain_mount([("base_link", "cam", MountTrack.constant(T0_MOUNT))], ["base_link"], "cam")
    assert found is not None and not found[2] and np.allclose(found[0].static, T0_MOUNT)


def _write_gimbal_log(path: Path, stamps: np.ndarray, degrees: np.ndarray, with_tf: bool = True) -> Path:
    """A replayable synthetic log whose camera sits on a gimbal: /tf_static gimbal -> camera, /tf base_link -> gimbal."""
    R_g_c = _gimbal(0.0)[:3, :3]  # the optical frame on a level gimbal

    def extra(w: object) -> None:
        w.write_tf_static("/tf_static", [Transform(100.0, "camera_gimbal_link", "camera_color_optical_frame",  # type: ignore[attr-defined]
                                                   np.zeros(3), matrix_to_quat(R_g_c[None])[0])], t=100.0)
        if not with_tf:
            return
        for t, d in zip(stamps, degrees, strict=True):
            a = math.radians(d)
            w.write_tf_static("/tf", [Transform(float(t), "base_link", "camera_gimbal_link",  # type: ignore[attr-defined]
                                                np.array(CFG.camera.extrinsic_translation),
                                                np.array([0.0, math.sin(a / 2), 0.0, math.cos(a / 2)]))], t=float(t))

    return rs.write_log(path, rs.Flight(duration=20.0), "ros1", tf_static=False, extra=extra)


def test_read_mount_from_a_log_with_tf(tmp_path: Path) -> None:
    stamps = np.array([100.0, 105.0, 110.0, 120.0])
    degrees = np.array([60.0, 60.0, 20.0, 20.0])
    log_path = _write_gimbal_log(tmp_path / "g.bag", stamps, degrees)
    with open_log(log_path) as log:
        roles = find_roles(log.topics)
        assert roles.tf == "/tf" and roles.tf_static == "/tf_static"
        found = read_mount(log, roles.tf_static, roles.tf, "camera_color_optical_frame", ["base_link"])
    assert found.source == "tf" and found.body_frame == "base_link" and found.dynamic_stamps == 4
    assert found.track is not None
    assert np.allclose(found.track.at([107.5])[0], _gimbal(40.0), atol=1e-9)
    assert np.allclose(found.track.at([102.0])[0], _gimbal(60.0), atol=1e-9)
    # without /tf the static part alone does not reach a body frame
    with open_log(log_path) as log:
        none = read_mount(log, "/tf_static", None, "camera_color_optical_frame", ["base_link"])
    assert none.track is None and "does not connect" in none.note


def test_frames_and_camera_poses_use_the_mount_at_the_stamp() -> None:
    track = MountTrack([0.0, 2.0], np.stack([_gimbal(60.0), _gimbal(20.0)]))
    fa = FrameAssembler(CameraModel.from_fov(640, 480, 60.0), track, 0.5)
    q = np.array([0.0, 0.0, 0.0, 1.0])
    for t in np.arange(0.0, 2.01, 0.1):
        fa.add_pose(PoseStamped(float(t), np.array([1.0, 2.0, 3.0]), q), float(t))
    frames = fa.add_detections(Detections(1.0, np.zeros((0, 4)), np.zeros(0)), 1.05)
    assert len(frames) == 1
    assert np.allclose(frames[0].T_w_c[:3, :3], _gimbal(40.0)[:3, :3], atol=1e-9)
    poses = np.array([[t, 1.0, 2.0, 3.0, *q] for t in np.arange(0.0, 2.01, 0.1)])
    cp = CameraPoses(poses, track, 0.5)
    T = cp.at(0.5)
    assert T is not None and np.allclose(T[:3, :3], _gimbal(50.0)[:3, :3], atol=1e-9)


def test_replay_records_the_gimbal_mount(tmp_path: Path) -> None:
    from pbrcli.pipeline.source import replay_log

    stamps = np.array([100.0, 110.0, 111.0, 125.0])
    log_path = _write_gimbal_log(tmp_path / "g.bag", stamps, np.array([60.0, 60.0, 30.0, 30.0]))
    res = replay_log([log_path], tmp_path / "run", CFG, record=False)
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["T_b_c_source"] == "tf" and info["roles"]["tf"] == "/tf"
    assert info["mount"]["dynamic"] and info["mount"]["stamps"] == 4
    assert info["mount"]["depression_deg"] == pytest.approx([30.0, 60.0])
    assert np.allclose(info["T_b_c"], _gimbal(60.0), atol=1e-9)  # the first (default) mount
    assert res.info["mount"]["source"] == "tf"


def test_a_live_mount_stream_gives_the_logged_mount(tmp_path: Path) -> None:
    """The closed loop's live replay and a later replay of its log use bit-identical mounts at the frame stamps."""
    from pbrcli.io.tf import MountStream

    stamps = 100.0 + np.arange(0.0, 40.0, 1 / 30)
    degrees = np.clip(60.0 - 2.0 * (stamps - 110.0), 15.0, 60.0)  # a slew from 60 to 15 deg
    log_path = _write_gimbal_log(tmp_path / "g.bag", stamps, degrees)
    with open_log(log_path) as log:
        roles = find_roles(log.topics)
        offline = read_mount(log, roles.tf_static, roles.tf, "camera_color_optical_frame", ["base_link"]).track
        static = [tr for m in log.messages([roles.tf_static]) for tr in to_transforms(m.decode())]
        stream = MountStream(static, "camera_color_optical_frame", ["base_link"])
        live, ts = [], []
        for k, m in enumerate(log.messages([roles.tf])):
            trs = to_transforms(m.decode())
            stream.add(trs, m.log_time)
            if k % 10 == 0:  # frames come at a third of the pose rate
                track = stream.track()
                assert track is not None
                live.append(track.at([trs[0].t])[0])
                ts.append(trs[0].t)
    assert offline is not None
    assert np.array_equal(np.array(live), offline.at(ts))
    assert np.degrees(offline.depression([105.0, 120.0, 139.0])) == pytest.approx([60.0, 40.0, 15.0])
