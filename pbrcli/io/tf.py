"""Read the camera mount ``T_b_c(t)`` from a log's ``/tf_static`` and ``/tf``.

The mount is the chain of transforms from a body frame to the camera's
optical frame (the CameraInfo's ``frame_id``). Its fixed parts are on
``/tf_static``; a gimbal's joint is on ``/tf``, stamped by its header, at
whatever rate the log has. :func:`read_mount` reads the static transforms
(the first :data:`STATIC_LIMIT` messages: they are latched and few) and every
``/tf`` message, keeps each edge's stamped values, finds the camera's path to
a body frame (:func:`pbrcli.geometry.mount.chain_mount`) and composes it.

Sources, in order: ``tf`` when a transform on the camera's path comes from
``/tf`` (a moving mount), else ``tf_static``, else None (the caller falls back
to the configuration). Both replay and the reconstruction workers call this,
so the mount they use is the same.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pbrcli.data import Transform
from pbrcli.errors import BadMessage
from pbrcli.geometry.mount import MountTrack, chain_mount
from pbrcli.geometry.se3 import quat_to_matrix

#: At most this many /tf_static messages are read.
STATIC_LIMIT = 200


@dataclass(frozen=True)
class MountReading:
    """What :func:`read_mount` found.

    ``track`` is None when no transform connects the camera to a body frame;
    ``source`` is "tf", "tf_static" or None; ``body_frame`` the frame used;
    ``dynamic_stamps`` how many stamped values the moving part has;
    ``bad_messages`` the TF messages that could not be used; ``note`` a
    one-line explanation when nothing was found.
    """

    track: MountTrack | None
    source: str | None
    body_frame: str | None
    dynamic_stamps: int
    bad_messages: int
    note: str


def _edge_tracks(stamped: dict[tuple[str, str], list[tuple[float, Any, Any]]]) -> list[tuple[str, str, MountTrack]]:
    out = []
    for (parent, child), items in stamped.items():
        t = np.array([it[0] for it in items], dtype=float)
        T = np.tile(np.eye(4), (len(items), 1, 1))
        T[:, :3, :3] = quat_to_matrix(np.array([it[2] for it in items], dtype=float))
        T[:, :3, 3] = np.array([it[1] for it in items], dtype=float)
        out.append((parent, child, MountTrack(t, T)))
    return out


def _chain(static: dict[tuple[str, str], list[tuple[float, Any, Any]]],
           dynamic: dict[tuple[str, str], list[tuple[float, Any, Any]]], camera_frame: str,
           body_frames: Sequence[str]) -> tuple[MountTrack, str, bool] | None:
    # a /tf edge that also has a static value is the moving one
    edges = _edge_tracks({k: v for k, v in static.items() if k not in dynamic}) + _edge_tracks(dynamic)
    return chain_mount(edges, body_frames, camera_frame)


def _stamp(tr: Transform, log_time: float) -> float:
    return tr.t if np.isfinite(tr.t) and tr.t > 0 else log_time


def read_mount(reader: Any, tf_static_topic: str | None, tf_topic: str | None, camera_frame: str,
               body_frames: Sequence[str]) -> MountReading:
    """The camera's mount (see the module text) from an open log ``reader``.

    A ``/tf`` transform whose header stamp is zero or not finite is stamped
    with its message's log time (s).
    """
    from pbrcli.io.messages import to_transforms

    if not camera_frame:
        return MountReading(None, None, None, 0, 0, "camera frame unknown (no CameraInfo frame_id)")
    bad = 0
    static: dict[tuple[str, str], list[tuple[float, Any, Any]]] = {}
    if tf_static_topic is not None:
        for n, msg in enumerate(reader.messages([tf_static_topic])):
            if n >= STATIC_LIMIT:
                break
            try:
                for tr in to_transforms(msg.decode()):
                    static[(tr.parent, tr.child)] = [(0.0, tr.translation, tr.rotation)]
            except BadMessage:
                bad += 1
    dynamic: dict[tuple[str, str], list[tuple[float, Any, Any]]] = {}
    if tf_topic is not None:
        for msg in reader.messages([tf_topic]):
            try:
                trs = to_transforms(msg.decode())
            except BadMessage:
                bad += 1
                continue
            for tr in trs:
                dynamic.setdefault((tr.parent, tr.child), []).append((_stamp(tr, msg.log_time), tr.translation,
                                                                      tr.rotation))
    found = _chain(static, dynamic, camera_frame, body_frames)
    if found is None:
        what = "/tf_static or /tf" if tf_topic else "/tf_static"
        return MountReading(None, None, None, 0, bad,
                            f"{what} does not connect camera frame '{camera_frame}' to a body frame")
    track, body, moving = found
    stamps = len(track.stamps) if moving else 0
    return MountReading(track, "tf" if moving else "tf_static", body, stamps, bad, "")


class MountStream:
    """The mount of a live log, as its ``/tf`` arrives: what :func:`read_mount` gives, over recent stamps.

    ``static`` are the ``/tf_static`` transforms; :meth:`add` takes each
    ``/tf`` message's transforms in log order. :meth:`track` is the chain
    over the last ``window_s`` s of dynamic values (the frames that need it
    are at most seconds old), built as :func:`read_mount` builds it, so that
    a live replay and a later replay of the log use the same mount.
    """

    def __init__(self, static: Sequence[Transform], camera_frame: str, body_frames: Sequence[str],
                 window_s: float = 20.0) -> None:
        self._static = {(tr.parent, tr.child): [(0.0, tr.translation, tr.rotation)] for tr in static}
        self._dynamic: dict[tuple[str, str], deque[tuple[float, Any, Any]]] = {}
        self.camera_frame = camera_frame
        self.body_frames = tuple(body_frames)
        self.window_s = window_s
        self._track: MountTrack | None = None
        self._fallback = _chain(self._static, {}, camera_frame, self.body_frames)

    def add(self, transforms: Sequence[Transform], log_time: float) -> None:
        """Take the transforms of one ``/tf`` message recorded at ``log_time`` (s)."""
        for tr in transforms:
            q = self._dynamic.setdefault((tr.parent, tr.child), deque())
            t = _stamp(tr, log_time)
            q.append((t, tr.translation, tr.rotation))
            while q and q[0][0] < t - self.window_s:
                q.popleft()
        self._track = None

    def track(self) -> MountTrack | None:
        """The chain now (None while nothing connects the camera to a body frame)."""
        if self._track is None:
            found = _chain(self._static, {k: list(v) for k, v in self._dynamic.items()}, self.camera_frame,
                           self.body_frames)
            if found is None:
                found = self._fallback
            self._track = None if found is None else found[0]
        return self._track
