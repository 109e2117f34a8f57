"""The camera mount over time, ``T_b_c(t)``: a fixed mount or a gimbal.

A gimbal camera changes its pitch relative to the body during a flight; ROS
logs it as time-varying transforms on ``/tf`` (the gimbal's joint) composed
with fixed ones on ``/tf_static`` (the optical frame on the gimbal).
:class:`MountTrack` holds the composed camera-to-body transform at a sorted
list of stamps and gives it at any stamp: translation linear, rotation
slerp between the two stamps around it. A stamp before the first or after
the last holds the nearest value (a gimbal that stopped reporting is taken
to have stayed where it was) and is counted in :attr:`MountTrack.held`.
A fixed mount is a track of one stamp.

:func:`gimbal_mount` is the gimbal model of the simulator and of the
documentation: the configured mount ``T_b_c0`` (depression ``delta_0``)
pitched about the body's y axis (FLU: left) by ``delta - delta_0``, about the
camera's own position.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbrcli.geometry.interpolate import slerp
from pbrcli.geometry.se3 import matrix_to_quat, quat_to_matrix

FloatArray = NDArray[np.float64]


class MountTrack:
    """Camera-to-body transform ``T_b_c(t)`` (4x4, m) at stamps ``t`` (s, log time).

    Parameters
    ----------
    stamps : (N,) array
        Strictly increasing stamps (s); N >= 1. Repeated stamps keep the last value.
    transforms : (N, 4, 4) array
        ``T_b_c`` at each stamp (rigid transforms).

    Attributes
    ----------
    held : int
        How many stamps queried so far lay outside ``[stamps[0], stamps[-1]]``
        of a track with more than one stamp (they got the nearest value).
    """

    def __init__(self, stamps: ArrayLike, transforms: ArrayLike) -> None:
        t = np.asarray(stamps, dtype=float).reshape(-1)
        T = np.asarray(transforms, dtype=float).reshape(-1, 4, 4)
        if len(t) == 0 or len(t) != len(T):
            raise ValueError("a mount track needs as many transforms as stamps, at least one")
        order = np.argsort(t, kind="stable")
        t, T = t[order], T[order]
        keep = np.append(np.diff(t) > 0, True)  # of equal stamps the last one wins
        self.stamps = t[keep]
        self.translations = T[keep, :3, 3].copy()
        q = matrix_to_quat(T[keep, :3, :3])
        # a continuous sign, so that slerp between neighbours takes the short way
        flip = np.concatenate([[False], np.sum(q[1:] * q[:-1], axis=1) < 0])
        sign = np.where(np.logical_xor.accumulate(flip), -1.0, 1.0)
        self.quaternions = q * sign[:, None]
        self.held = 0

    @classmethod
    def constant(cls, T_b_c: ArrayLike) -> MountTrack:
        """A fixed mount: ``T_b_c`` at every stamp."""
        return cls(np.zeros(1), np.asarray(T_b_c, dtype=float).reshape(1, 4, 4))

    @classmethod
    def from_array(cls, rows: ArrayLike) -> MountTrack:
        """A track from (N, 8) rows t, x, y, z, qx, qy, qz, qw (the layout of :meth:`to_array`)."""
        a = np.asarray(rows, dtype=float).reshape(-1, 8)
        T = np.tile(np.eye(4), (len(a), 1, 1))
        T[:, :3, :3] = quat_to_matrix(a[:, 4:8])
        T[:, :3, 3] = a[:, 1:4]
        return cls(a[:, 0], T)

    def to_array(self) -> FloatArray:
        """(N, 8) rows t, x, y, z, qx, qy, qz, qw (m; the poses.npy layout)."""
        return np.column_stack([self.stamps, self.translations, self.quaternions])

    @property
    def is_static(self) -> bool:
        """True when the mount never changes (one stamp, or every stamp the same transform)."""
        return bool(len(self.stamps) == 1 or (np.ptp(self.translations, axis=0).max() < 1e-9
                                              and np.ptp(self.quaternions, axis=0).max() < 1e-9))

    @property
    def static(self) -> FloatArray:
        """The first transform (4, 4): the mount a log without ``/tf`` would give, and run.json's ``T_b_c``."""
        return self.at(np.array([self.stamps[0]]), count=False)[0]

    def at(self, t: ArrayLike, count: bool = True) -> FloatArray:
        """``T_b_c`` (N, 4, 4) at stamps ``t`` (N,) s; outside the track the nearest end is held (and counted)."""
        tt = np.asarray(t, dtype=float).reshape(-1)
        n = len(self.stamps)
        out = np.tile(np.eye(4), (len(tt), 1, 1))
        if n == 1:
            out[:, :3, :3] = quat_to_matrix(self.quaternions)[0]
            out[:, :3, 3] = self.translations[0]
            return out
        if count:
            self.held += int(np.count_nonzero((tt < self.stamps[0]) | (tt > self.stamps[-1])))
        tc = np.clip(tt, self.stamps[0], self.stamps[-1])
        i = np.clip(np.searchsorted(self.stamps, tc, side="right") - 1, 0, n - 2)
        s = (tc - self.stamps[i]) / (self.stamps[i + 1] - self.stamps[i])
        out[:, :3, 3] = self.translations[i] + s[:, None] * (self.translations[i + 1] - self.translations[i])
        out[:, :3, :3] = quat_to_matrix(slerp(self.quaternions[i], self.quaternions[i + 1], s))
        return out

    def depression(self, t: ArrayLike) -> FloatArray:
        """Depression (N,) rad of the optical axis below the body's horizontal plane at stamps ``t``.

        ``asin(-z_b . R_b_c e_z)``: the optical axis is the camera's z; FLU's
        up is the body's z. With a level body it is the camera's depression.
        """
        T = self.at(t, count=False)
        return np.asarray(np.arcsin(np.clip(-T[:, 2, 2], -1.0, 1.0)))


def compose(a: MountTrack, b: MountTrack) -> MountTrack:
    """The track of ``T_a(t) @ T_b(t)`` at the union of both tracks' stamps."""
    if len(a.stamps) == 1 and len(b.stamps) == 1:
        return MountTrack.constant(a.at([0.0], count=False)[0] @ b.at([0.0], count=False)[0])
    stamps = np.union1d(a.stamps if len(a.stamps) > 1 else [], b.stamps if len(b.stamps) > 1 else [])
    return MountTrack(stamps, a.at(stamps, count=False) @ b.at(stamps, count=False))


def invert_track(a: MountTrack) -> MountTrack:
    """The track of ``T(t)^-1``."""
    T = a.at(a.stamps, count=False)
    R = np.transpose(T[:, :3, :3], (0, 2, 1))
    inv = np.tile(np.eye(4), (len(T), 1, 1))
    inv[:, :3, :3] = R
    inv[:, :3, 3] = -np.einsum("nij,nj->ni", R, T[:, :3, 3])
    return MountTrack(a.stamps, inv)


def pitch_matrix(angle: float) -> FloatArray:
    """(4, 4) rotation by ``angle`` rad about the body's y axis (FLU): positive pitches the nose down."""
    c, s = math.cos(angle), math.sin(angle)
    T = np.eye(4)
    T[0, 0], T[0, 2], T[2, 0], T[2, 2] = c, s, -s, c
    return T


def gimbal_mount(T_b_c0: ArrayLike, depression0: float, depression: ArrayLike) -> FloatArray:
    """Mounts (N, 4, 4) of the configured mount ``T_b_c0`` (depression ``depression0``) pitched to ``depression``.

    ``R_b_c = R_y(delta - delta_0) R_b_c0``, translation unchanged (the
    gimbal turns about the camera); angles in rad.
    """
    T0 = np.asarray(T_b_c0, dtype=float)
    d = np.asarray(depression, dtype=float).reshape(-1)
    out = np.tile(T0, (len(d), 1, 1))
    c, s = np.cos(d - depression0), np.sin(d - depression0)
    Ry = np.zeros((len(d), 3, 3))
    Ry[:, 0, 0], Ry[:, 0, 2], Ry[:, 1, 1], Ry[:, 2, 0], Ry[:, 2, 2] = c, s, 1.0, -s, c
    out[:, :3, :3] = Ry @ T0[:3, :3]
    return out


def chain_mount(edges: Iterable[tuple[str, str, MountTrack]], body_frames: Sequence[str],
                camera_frame: str) -> tuple[MountTrack, str, bool] | None:
    """The camera's mount in the first connected body frame, through a tree of (parent, child, T_parent_child) edges.

    Edges are static (one stamp) or dynamic tracks; each can be walked both
    ways (inverted child-to-parent). A breadth-first search from
    ``camera_frame`` reaches the body frames; the first of ``body_frames``
    (in that order) that is reached is used, and the tracks on its path are
    composed. Returns ``(T_b_c track, body frame, dynamic)`` with
    ``dynamic`` True when any edge on the path changes with time, or None when
    no body frame is connected.
    """
    adj: dict[str, list[tuple[str, MountTrack, bool]]] = {}
    for parent, child, track in edges:
        adj.setdefault(parent, []).append((child, track, False))
        adj.setdefault(child, []).append((parent, track, True))
    cam = camera_frame.lstrip("/")
    # prev[f] = (frame one step nearer the camera, edge track, inverted?)
    prev: dict[str, tuple[str, MountTrack, bool] | None] = {cam: None}
    queue = deque([cam])
    while queue:
        f = queue.popleft()
        for nxt, track, inverted in adj.get(f, []):
            if nxt not in prev:
                prev[nxt] = (f, track, inverted)
                queue.append(nxt)
    for body in body_frames:
        b = body.lstrip("/")
        if b not in prev:
            continue
        # Walk from the body frame back to the camera: T_b_c = T_b_f1 @ T_f1_f2 @ ... @ T_fk_c.
        total = MountTrack.constant(np.eye(4))
        dynamic = False
        f = b
        while prev[f] is not None:
            step = prev[f]
            assert step is not None
            nearer, track, inverted = step
            # walking towards the camera needs T_f_nearer; an edge reached child-to-parent
            # (inverted) is stored as T_f_nearer already
            T_f_n = track if inverted else invert_track(track)
            dynamic = dynamic or len(track.stamps) > 1
            total = compose(total, T_f_n)
            f = nearer
        return total, b, dynamic
    return None
