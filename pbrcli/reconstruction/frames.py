"""Which frames reconstruct a target, colour-depth pairing, and each frame's camera pose.

- The mapping pass of a target is the span of log time between the motion
  decision that entered ``mapping`` for it and the next motion decision.
- Without such a decision (the flight did not follow the plan), a frame is
  used when its camera sees the target's b-cylinder: the cylinder's centre
  (mid height on the axis) projects inside the image at a depth within the
  integration range. These frames also replace the pass's when they are
  clearly more (``pbrcli.reconstruction.target.load_frames``).
- Colour and depth frames pair by stamp: each depth frame takes the nearest
  colour frame within ``max_dt`` s, one-to-one (the closest pairs first), so
  a frame with no partner is dropped and counted.
- A frame's camera pose is ``T_w_c = T_w_b(t) @ T_b_c(t)`` with ``T_w_b``
  interpolated in the pose stream (linear position, slerp rotation) and
  ``T_b_c(t)`` the mount at the stamp (fixed, or a gimbal's track).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.interpolate import PoseInterpolator
from pbrcli.geometry.mount import MountTrack
from pbrcli.geometry.se3 import invert, make_transform
from pbrcli.reconstruction.clean import BCylinder

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Pairing:
    """Colour-depth pairs as indices into the two stamp lists, and what was left unpaired."""

    color_index: NDArray[np.int64]
    depth_index: NDArray[np.int64]
    unpaired_color: int
    unpaired_depth: int

    def __len__(self) -> int:
        return int(self.color_index.shape[0])


def pair_by_stamp(color_t: FloatArray, depth_t: FloatArray, max_dt: float) -> Pairing:
    """Pair colour and depth stamps (s) one-to-one within ``max_dt`` s, closest pairs first.

    Candidate pairs are each depth frame with its two neighbouring colour
    frames in time (the nearest one is one of them); they are accepted in
    order of ``|t_c - t_d|`` while neither frame is taken. Pairs come out in
    depth-stamp order.
    """
    ct = np.asarray(color_t, dtype=float)
    dt_ = np.asarray(depth_t, dtype=float)
    if len(ct) == 0 or len(dt_) == 0:
        return Pairing(np.zeros(0, np.int64), np.zeros(0, np.int64), len(ct), len(dt_))
    order = np.argsort(ct, kind="stable")
    cs = ct[order]
    j = np.searchsorted(cs, dt_)
    cand_d = np.concatenate([np.arange(len(dt_)), np.arange(len(dt_))])
    cand_c = np.concatenate([np.clip(j - 1, 0, len(cs) - 1), np.clip(j, 0, len(cs) - 1)])
    gap = np.abs(cs[cand_c] - dt_[cand_d])
    keep = gap <= max_dt
    cand_d, cand_c, gap = cand_d[keep], cand_c[keep], gap[keep]
    used_c = np.zeros(len(cs), bool)
    used_d = np.zeros(len(dt_), bool)
    out_c, out_d = [], []
    for k in np.argsort(gap, kind="stable"):
        c, d = cand_c[k], cand_d[k]
        if not used_c[c] and not used_d[d]:
            used_c[c] = used_d[d] = True
            out_c.append(order[c])
            out_d.append(d)
    ci, di = np.asarray(out_c, np.int64), np.asarray(out_d, np.int64)
    s = np.argsort(dt_[di], kind="stable")
    return Pairing(ci[s], di[s], int(len(ct) - len(ci)), int(len(dt_) - len(di)))


def mapping_windows(events: Iterable[Mapping[str, Any]], target_id: int) -> list[tuple[float, float]]:
    """Spans (t_start, t_end) of log time during which the UAV was mapping ``target_id``.

    A span opens at a ``motion`` event with ``to == "mapping"`` for the target
    and closes at the next ``motion`` event; a span still open at the end of
    the events closes at infinity.
    """
    spans: list[tuple[float, float]] = []
    start: float | None = None
    for ev in events:
        if ev.get("kind") != "motion":
            continue
        t = float(ev["t"])
        if start is not None:
            spans.append((start, t))
            start = None
        target = ev.get("target")
        if ev.get("to") == "mapping" and target is not None and int(target) == int(target_id):
            start = t
    if start is not None:
        spans.append((start, float("inf")))
    return spans


def in_windows(t: FloatArray, windows: list[tuple[float, float]]) -> NDArray[np.bool_]:
    """Mask of stamps ``t`` (s) inside any of the spans (boundaries included)."""
    t = np.asarray(t, dtype=float)
    mask = np.zeros(t.shape, bool)
    for a, b in windows:
        mask |= (t >= a) & (t <= b)
    return mask


class CameraPoses:
    """Camera poses ``T_w_c = T_w_b(t) @ T_b_c(t)`` at any stamp of the pose stream.

    ``poses`` is the RUN's (N, 8) array: t, x, y, z, qx, qy, qz, qw (s, m);
    ``T_b_c`` a fixed (4, 4) mount or a :class:`~pbrcli.geometry.mount.MountTrack`.
    """

    def __init__(self, poses: FloatArray, T_b_c: FloatArray | MountTrack, max_gap_s: float) -> None:
        self._interp = PoseInterpolator(max_gap_s)
        for row in np.asarray(poses, dtype=float):
            self._interp.append(row[0], row[1:4], row[4:8])
        self.mount = T_b_c if isinstance(T_b_c, MountTrack) else MountTrack.constant(T_b_c)
        self.T_b_c = self.mount.static

    def at(self, t: float) -> FloatArray | None:
        """(4, 4) camera-to-world pose at stamp ``t``, or None when the stream has no pose there."""
        p = self._interp.at(t)
        if p is None:
            return None
        T_b_c = self.T_b_c if len(self.mount.stamps) == 1 else self.mount.at(np.array([t]))[0]
        return make_transform(p[0], p[1]) @ T_b_c

    def many(self, stamps: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
        """(N, 4, 4) poses at ``stamps`` (identity where absent) and the mask of stamps that have one."""
        out = np.tile(np.eye(4), (len(stamps), 1, 1))
        ok = np.zeros(len(stamps), bool)
        for i, t in enumerate(stamps):
            T = self.at(float(t))
            if T is not None:
                out[i], ok[i] = T, True
        return out, ok


def sees_cylinder(T_w_c: FloatArray, camera: CameraModel, cylinder: BCylinder,
                  depth_min: float, depth_max: float) -> NDArray[np.bool_]:
    """Mask of camera poses (N, 4, 4) that see the b-cylinder's centre within the image and depth range."""
    centre = np.array([cylinder.centre[0], cylinder.centre[1], 0.5 * (cylinder.z_min + cylinder.z_max), 1.0])
    if len(T_w_c) == 0:
        return np.zeros(0, bool)
    T_c_w = np.array([invert(T) for T in T_w_c])
    pc = T_c_w @ centre  # (N, 4)
    uv, front = camera.project(pc[:, :3])
    z = pc[:, 2]
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= camera.width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= camera.height - 1)
    return np.asarray(front & inside & (z >= depth_min) & (z <= depth_max + cylinder.radius))
