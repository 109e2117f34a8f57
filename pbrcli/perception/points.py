"""3D points tracking: the particle filter of m 3D points per target (method.md, perception step 3).

:class:`PointsTracker` is the stage. Each tracking iteration is either a
detection message (:meth:`PointsTracker.step`: edge check, association,
keyframe updates, generation of new targets, ageing) or, when no message
comes, a timer tick (:meth:`PointsTracker.tick`: ageing only). It returns the
:class:`~pbrcli.perception.events.TargetEvent` list of what happened; the
pipeline writes those and the motion supervisor reacts to them.
``docs/points-tracking.md`` gives the algorithm and every choice made where
method.md is silent.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

from pbrcli.config import PointsConfig
from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import invert
from pbrcli.perception.events import TargetEvent
from pbrcli.perception.particles import (
    box_corners,
    count_inside,
    depth_range_from_ground,
    enlarge_box,
    generate_points,
    near_edge,
    update_points,
)
from pbrcli.perception.targets import Target, TargetState, gaussian_kld

FloatArray = NDArray[np.float64]

__all__ = ["CameraView", "PointsTracker", "Target", "TargetEvent", "TargetState", "relative_yaw"]

#: States whose points the tracker still refines and that T_pts_missing can deregister.
_ACTIVE = (TargetState.TRACKING, TargetState.CONVERGING)


@dataclass(frozen=True)
class CameraView:
    """The geometry of one image.

    ``t`` log time (s); ``T_w_c`` (4, 4) camera optical frame -> world (local
    ENU, m); ``camera`` the intrinsics (boxes are undistorted px of it);
    ``ground_z`` world height (m) of the ground under the UAV when known
    (it bounds the generation depth range).
    """

    t: float
    T_w_c: FloatArray
    camera: CameraModel
    ground_z: float | None = None


def relative_yaw(T_w_a: FloatArray, T_w_b: FloatArray) -> float:
    """Turn about the world vertical (rad, in [-pi, pi]) from camera pose a to camera pose b.

    The yaw of ``R_ab = R_w_b R_w_a^T``: exact for a pure heading change
    whatever the camera's depression (a nadir camera has no heading of its
    own viewing axis), an approximation when pitch or roll change too.
    """
    R = T_w_b[:3, :3] @ T_w_a[:3, :3].T
    return float(math.atan2(R[1, 0], R[0, 0]))


class PointsTracker:
    """Every target's particle filter, association of tracked boxes to targets, and target states.

    Parameters
    ----------
    cfg : the ``[points]`` configuration (m, N_pts fraction, keyframe
        thresholds, noise, w1/w2, h_c, KLD threshold and N_KLD,
        T_pts_missing, grace updates, duplicate radius, depth range).
    rng : the run's one generator; every random draw of the stage comes from it.

    Attributes
    ----------
    targets : live targets by id (ids 1, 2, ... in creation order); mapped
        ones stay here forever, deregistered ones move to ``history``.
    history : deregistered targets, in the order they were removed.
    dropped_boxes : counts of boxes refused before association, by reason
        (``near_edge``, ``invalid``: non-finite, empty or inverted).
    iterations : tracking iterations so far (steps + ticks).
    """

    def __init__(self, cfg: PointsConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.targets: dict[int, Target] = {}
        self.history: list[Target] = []
        self.dropped_boxes: Counter[str] = Counter()
        self.iterations = 0
        self._next_id = 1

    # ------------------------------------------------------------------ iterations

    def step(self, view: CameraView, boxes: ArrayLike, track_ids: ArrayLike, searching: bool) -> list[TargetEvent]:
        """One tracking iteration with a detection message.

        ``boxes`` (N, 4) xmin, ymin, xmax, ymax (undistorted px) of the SORT
        tracks registered and matched in this image, ``track_ids`` (N,) their
        ids; ``searching`` whether the UAV is in its search (lawn-mower)
        state, the only time new targets are generated (unless
        ``cfg.generate_only_when_searching`` is off).
        """
        self.iterations += 1
        events: list[TargetEvent] = []
        boxes_a, ids_a = self._usable_boxes(view.camera, boxes, track_ids)
        T_c_w = invert(view.T_w_c)
        live = list(self.targets.values())
        seen: set[int] = set()
        paired: set[int] = set()
        if live and len(boxes_a):
            counts = np.empty((len(boxes_a), len(live)))
            fractions = np.empty_like(counts)
            for k, target in enumerate(live):
                counts[:, k] = count_inside(T_c_w, view.camera, target.points, boxes_a)
                fractions[:, k] = counts[:, k] / target.points.shape[0]
            rows, cols = linear_sum_assignment(fractions, maximize=True)
            for i, k in zip(rows.tolist(), cols.tolist(), strict=True):
                if fractions[i, k] < self.cfg.n_pts_fraction:
                    continue  # too few of the target's points in the box: not the same rock
                paired.add(i)
                if self._associate(live[k], view, T_c_w, boxes_a[i], int(ids_a[i]), int(counts[i, k]), events):
                    seen.add(live[k].id)
        self._age(view.t, seen, events)
        if searching or not self.cfg.generate_only_when_searching:
            for i in range(len(boxes_a)):
                if i not in paired:
                    self._create(view, boxes_a[i], int(ids_a[i]), events)
        return events

    def tick(self, t: float) -> list[TargetEvent]:
        """One tracking iteration with no detection message (the authors' 2 Hz timer, in log time ``t``)."""
        self.iterations += 1
        events: list[TargetEvent] = []
        self._age(t, set(), events)
        return events

    # ------------------------------------------------------------------ supervisor calls

    def mark_mapped(self, target_id: int, points: ArrayLike, t: float) -> list[TargetEvent]:
        """Target ``target_id`` was reconstructed: its points become ``points`` (n, 3) world m and it is mapped for good.

        Converged targets whose centre lies within ``cfg.duplicate_radius``
        of the new mapped one are duplicates and are deregistered.
        """
        target = self._live(target_id)
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        if pts.shape[0] < 2 or not np.all(np.isfinite(pts)):
            raise ValueError(f"target {target_id}: mapped points must be at least 2 finite (n, 3) points")
        events: list[TargetEvent] = []
        target.set_points(pts)
        target.iterations_since_update = 0
        if target.state != TargetState.MAPPED:
            self._enter(target, TargetState.MAPPED, t, events)
        for other in list(self.targets.values()):
            if other.state == TargetState.CONVERGED:
                self._check_duplicate(other, t, events)
        return events

    def mark_duplicate(self, target_id: int, of: int, t: float) -> list[TargetEvent]:
        """Deregister live target ``target_id`` at log time ``t`` as a second target on the rock of target ``of``.

        The target keeps ``duplicate_of = of`` (targets.json), so that
        neither reconstruct nor the report takes it for a rock of its own;
        the ``target_duplicate`` event carries the distance (m) between
        their centres.
        """
        target = self._live(target_id)
        other = next((tg for tg in self.all_targets() if tg.id == of), None)
        dist = float(np.linalg.norm(other.centre - target.centre)) if other is not None else float("nan")
        target.duplicate_of = of
        events = [TargetEvent(t, "target_duplicate", target.id, {"of": of, "distance": dist})]
        self._deregister(target, t, "duplicate", events)
        return events

    def drop(self, target_id: int, t: float, reason: str) -> list[TargetEvent]:
        """Deregister target ``target_id`` at log time ``t`` for ``reason`` (e.g. unverified after a full circle).

        Dropping a target that is already deregistered does nothing.
        """
        if any(h.id == target_id for h in self.history):
            return []
        events: list[TargetEvent] = []
        self._deregister(self._live(target_id), t, reason, events)
        return events

    def all_targets(self) -> list[Target]:
        """Every target ever created, live and deregistered, by id."""
        return sorted([*self.targets.values(), *self.history], key=lambda tg: tg.id)

    # ------------------------------------------------------------------ internals

    def _live(self, target_id: int) -> Target:
        try:
            return self.targets[target_id]
        except KeyError:
            raise KeyError(f"no live target {target_id}") from None

    def _usable_boxes(self, camera: CameraModel, boxes: ArrayLike, track_ids: ArrayLike) -> tuple[FloatArray, NDArray[np.int64]]:
        """The boxes that pass validity and the edge check, with their track ids."""
        b = np.asarray(boxes, dtype=float).reshape(-1, 4)
        ids = np.asarray(track_ids, dtype=np.int64).reshape(-1)
        if ids.shape[0] != b.shape[0]:
            raise ValueError(f"{b.shape[0]} boxes but {ids.shape[0]} track ids")
        valid = np.all(np.isfinite(b), axis=1) & (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])
        edge = valid & near_edge(np.where(valid[:, None], b, 0.0), self.cfg.edge_margin_px, camera.width, camera.height)
        self.dropped_boxes["invalid"] += int((~valid).sum())
        self.dropped_boxes["near_edge"] += int(edge.sum())
        keep = valid & ~edge
        return b[keep], ids[keep]

    def _is_keyframe(self, target: Target, T_w_c: FloatArray) -> bool:
        """The camera moved more than keyframe_translation, or turned more than keyframe_yaw_deg, since the target's keyframe."""
        moved = float(np.linalg.norm(T_w_c[:3, 3] - target.keyframe_T_w_c[:3, 3]))
        turned = abs(relative_yaw(target.keyframe_T_w_c, T_w_c))
        return moved > self.cfg.keyframe_translation or turned > math.radians(self.cfg.keyframe_yaw_deg)

    def _associate(
        self, target: Target, view: CameraView, T_c_w: FloatArray, box: FloatArray, track_id: int, inside: int,
        events: list[TargetEvent],
    ) -> bool:
        """Handle an accepted pair (box, target); return whether it confirmed the target (False on a miss)."""
        t = view.t
        box_t = (float(box[0]), float(box[1]), float(box[2]), float(box[3]))
        target.observations.append((t, box_t, track_id))
        events.append(TargetEvent(t, "target_associated", target.id,
                                  {"track_id": track_id, "inside": inside, "box": list(box_t)}))
        if target.state not in _ACTIVE or not self._is_keyframe(target, view.T_w_c):
            return True
        cfg = self.cfg
        new = update_points(target.points, T_c_w, view.camera, box, cfg.noise_std, cfg.w1, cfg.w2, self.rng)
        if new is None:
            events.append(TargetEvent(t, "target_miss", target.id, {"reason": "zero_weights"}))
            return False
        old_centre, old_cov = target.set_points(new)
        target.kld = gaussian_kld(target.centre, target.covariance, old_centre, old_cov)
        target.n_updates += 1
        target.keyframe_T_w_c = np.array(view.T_w_c, dtype=float)
        target.last_update_t = t
        events.append(TargetEvent(t, "target_update", target.id, {
            "n_updates": target.n_updates, "entropy": target.entropy, "kld": target.kld,
            "centre": [float(v) for v in target.centre]}))
        self._advance_state(target, t, events)
        return True

    def _advance_state(self, target: Target, t: float, events: list[TargetEvent]) -> None:
        """The state rules after an update: converging when h < h_c, converged after N_KLD small KLDs while converging."""
        cfg = self.cfg
        if target.n_updates < cfg.min_updates_for_state_change:
            return
        if target.state == TargetState.TRACKING:
            if target.entropy < cfg.h_c:
                target.kld_streak = 0
                self._enter(target, TargetState.CONVERGING, t, events)
        elif target.state == TargetState.CONVERGING:
            target.kld_streak = target.kld_streak + 1 if target.kld < cfg.kld_threshold else 0
            if target.kld_streak >= cfg.n_kld:
                self._enter(target, TargetState.CONVERGED, t, events)
                self._check_duplicate(target, t, events)

    def _check_duplicate(self, target: Target, t: float, events: list[TargetEvent]) -> None:
        """Deregister a converged target whose centre lies within duplicate_radius of a mapped one (the nearest is named)."""
        mapped = [tg for tg in self.targets.values() if tg.state == TargetState.MAPPED and tg.id != target.id]
        if not mapped:
            return
        dist = np.linalg.norm(np.array([tg.centre for tg in mapped]) - target.centre, axis=1)
        k = int(np.argmin(dist))
        if dist[k] <= self.cfg.duplicate_radius:
            events.extend(self.mark_duplicate(target.id, mapped[k].id, t))

    def _age(self, t: float, seen: set[int], events: list[TargetEvent]) -> None:
        """Count one more iteration without confirmation for every live target not in ``seen``; deregister the overdue."""
        for target in list(self.targets.values()):
            if target.id in seen:
                target.iterations_since_update = 0
                continue
            target.iterations_since_update += 1
            if target.state in _ACTIVE and target.iterations_since_update >= self.cfg.t_pts_missing:
                self._deregister(target, t, "missing", events)

    def _create(self, view: CameraView, box: FloatArray, track_id: int, events: list[TargetEvent]) -> None:
        """Paper Algorithm 1 on one unpaired box: a new tracking target."""
        cfg, cam = self.cfg, view.camera
        enlarged = enlarge_box(box, cfg.box_enlarge_px, cam.width, cam.height)
        d_min, d_max, from_ground = cfg.depth_min, cfg.depth_max, False
        if cfg.depth_from_altitude and view.ground_z is not None:
            d_min, d_max, from_ground = depth_range_from_ground(
                view.T_w_c, cam.rays(box_corners(enlarged)), float(view.ground_z), cfg.rock_height_max,
                cfg.ground_tolerance, cfg.depth_min, cfg.ground_depth_limit)
        points = generate_points(view.T_w_c, cam, enlarged, cfg.m, d_min, d_max, self.rng)
        target = Target.from_points(self._next_id, points, view.t, view.T_w_c, track_id)
        self._next_id += 1
        box_t = (float(box[0]), float(box[1]), float(box[2]), float(box[3]))
        target.observations.append((view.t, box_t, track_id))
        self.targets[target.id] = target
        events.append(TargetEvent(view.t, "target_created", target.id, {
            "track_id": track_id, "box": list(box_t), "d_min": d_min, "d_max": d_max,
            "depth_from_ground": from_ground, "n_points": cfg.m, "state": TargetState.TRACKING.value}))

    def _enter(self, target: Target, state: TargetState, t: float, events: list[TargetEvent]) -> None:
        previous = target.enter(state, t)
        events.append(TargetEvent(t, "target_state", target.id, {"from": previous.value, "to": state.value}))

    def _deregister(self, target: Target, t: float, reason: str, events: list[TargetEvent]) -> None:
        self._enter(target, TargetState.DEREGISTERED, t, events)
        events.append(TargetEvent(t, "target_deregistered", target.id, {"reason": reason}))
        del self.targets[target.id]
        self.history.append(target)
