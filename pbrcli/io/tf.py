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

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pbrcli.errors import BadMessage
from pbrcli.geometry.mount import MountTrack, chain_mount, quat_to_matrices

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
        T[:, :3, :3] = quat_to_matrices(np.array([it[2] for it in items], dtype=float))
        T[:, :3, 3] = np.array([it[1] for it in items], dtype=float)
        out.append((parent, child, MountTrack(t, T)))
    return out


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
                t = tr.t if np.isfinite(tr.t) and tr.t > 0 else msg.log_time
                dynamic.setdefault((tr.parent, tr.child), []).append((t, tr.translation, tr.rotation))
    # a /tf edge that also has a static value is the moving one
    edges = _edge_tracks({k: v for k, v in static.items() if k not in dynamic}) + _edge_tracks(dynamic)
    found = chain_mount(edges, body_frames, camera_frame)
    if found is None:
        what = "/tf_static or /tf" if tf_topic else "/tf_static"
        return MountReading(None, None, None, 0, bad,
                            f"{what} does not connect camera frame '{camera_frame}' to a body frame")
    track, body, moving = found
    stamps = len(track.stamps) if moving else 0
    return MountReading(track, "tf" if moving else "tf_static", body, stamps, bad, "")
