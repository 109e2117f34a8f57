"""Pose refinement of a mapping pass: RGB-D odometry edges in a pose graph anchored to the logged poses.

The flight controller's poses drift by decimetres, far more than a TSDF
voxel, but the drift is slow: between frames close in time or in space the
logged relative pose is nearly right. So

1. for pairs of frames that see the same surface (neighbours in time, and
   "loop" pairs whose logged camera centres are close and whose optical
   axes agree), Open3D's multi-scale hybrid RGB-D odometry
   (photometric + point-to-plane) refines the relative pose ``T_j_i``
   starting from the logged one; a pair is kept when its fitness (share of
   pixels with a correspondence) is high enough and its correction stays
   within what drift can explain;
2. a pose graph holds one node per frame and one fixed anchor node (the
   world); odometry edges carry the information matrix of their
   correspondences, and each frame has a very weak prior edge to the anchor,
   its logged pose ``T_w_c`` with information ``diag(1/s_r^2 I, 1/s_t^2 I)``
   (``s_t`` = prior translation std, m; ``s_r`` = prior rotation std, rad):
   weak in translation (10 m: it only fixes the gauge; the logged position
   drifts by decimetres) but near the log's own accuracy in rotation
   (0.5 deg: attitude comes from gyros and accelerometers, so it holds
   gravity and drifts only slowly in yaw). Measured on the sample flight,
   a 30 deg rotation prior let the chain of odometry edges bend: frames
   ended 2-4 deg off in absolute attitude (the log: under 0.6 deg) and the
   fused rock 13.1 mm from the true surface after a rigid fit; with 0.5 deg,
   7.3 mm (docs/reconstruction.md, table B);
   consecutive frames also get an edge holding their logged relative
   rotation (the attitude estimate is gyro-based, locally much better than
   the position: measured on the simulator, odometry's relative rotation
   was worse than the log's, 0.21 vs 0.08 deg median);
3. Levenberg-Marquardt (Open3D ``global_optimization``) finds the poses
   that agree with the odometry; a pair the solution disagrees with (more
   than 4 cm or 2 deg) is registered again from the solution, whose
   relative pose is much nearer the truth than the log's was, and the graph
   solved again (:meth:`PoseRefiner._solve_consistent`). Then
   :func:`anchor_to_log` moves them rigidly onto the logged poses (least
   squares): the relative geometry
   comes from the images and the placement in the world from the log, so
   the cloud stays georeferenced.

Each frame's correction is reported as ``|t_refined - t_logged|`` (m) and
the angle of ``R_logged^T R_refined`` (deg). A frame is ``connected`` when
accepted odometry edges tie it to the largest group of frames: the others
(an approach seen from far, whose few depth pixels fail the fitness gate;
a circle whose odometry failed) keep their logged placement, decimetres
off the rest, and are better left out of the fusion (measured, after a
rigid fit: 7.3 -> 2.3 mm on the sample flight, 29.8 -> 2.2 and 5.6 -> 1.8
mm on two blender_field targets, 9.5 -> 2.4 mm on table A's pass).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.geometry.camera import CameraModel
from pbrcli.geometry.se3 import invert
from pbrcli.reconstruction.rgbd import clean_depth, open3d_intrinsics, to_tensor

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RefinementResult:
    """Refined camera-to-world poses (N, 4, 4) and each pose's correction (m, deg); edge counts.

    ``connected`` (N,) marks the frames in the largest group tied together by
    accepted odometry edges (all True when there are fewer than two frames).
    """

    T_w_c: FloatArray
    translation_correction: FloatArray
    rotation_correction_deg: FloatArray
    n_edges: int
    n_rejected: int
    connected: NDArray[np.bool_] | None = None

    def summary(self) -> dict[str, float | int]:
        """Median and maximum corrections, and edge counts, for reconstruction.json."""
        t, r = self.translation_correction, self.rotation_correction_deg
        if len(t) == 0:
            return {"edges": self.n_edges, "rejected_edges": self.n_rejected}
        out: dict[str, float | int] = {
            "translation_median_m": float(np.median(t)), "translation_max_m": float(t.max()),
            "rotation_median_deg": float(np.median(r)), "rotation_max_deg": float(r.max()),
            "edges": self.n_edges, "rejected_edges": self.n_rejected}
        if self.connected is not None:
            out["unconnected_frames"] = int(len(self.connected) - np.count_nonzero(self.connected))
        return out


@dataclass(frozen=True)
class _Odometry:
    """An accepted odometry result: frame i's pose in frame j's (``p_j = T_ji p_i``) and its information (6, 6)."""

    i: int
    j: int
    T_ji: FloatArray
    information: FloatArray


def _bridging(n: int, kept: list[_Odometry], dropped: list[_Odometry], min_frames: int) -> list[_Odometry]:
    """Those of ``dropped`` that join two groups of frames ``kept`` leaves apart, each of at least ``min_frames``.

    Union-find over the ``n`` frames, ``dropped`` taken in the order given.
    """
    parent = list(range(n))
    size = [1] * n

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    def union(a: int, b: int) -> None:
        parent[a] = b
        size[b] += size[a]

    for e in kept:
        a, b = find(e.i), find(e.j)
        if a != b:
            union(a, b)
    out = []
    for e in dropped:
        a, b = find(e.i), find(e.j)
        if a != b and min(size[a], size[b]) >= min_frames:
            union(a, b)
            out.append(e)
    return out


def components(n: int, edges: list[tuple[int, int]]) -> NDArray[np.int64]:
    """Label (n,) of each node's connected component in the undirected graph ``edges``, numbered in node order."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if n == 0:
        return np.zeros(0, dtype=np.int64)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    return np.asarray(connected_components(adj, directed=False)[1], dtype=np.int64)


def largest_component(n: int, edges: list[tuple[int, int]]) -> NDArray[np.bool_]:
    """Mask (n,) of the nodes in the largest connected component of the undirected graph ``edges``.

    Ties go to the component holding the lowest node index (deterministic).
    """
    if n == 0:
        return np.zeros(0, dtype=bool)
    labels = components(n, edges)
    # argmax returns the first maximum; labels are numbered in node order.
    return np.asarray(labels == int(np.argmax(np.bincount(labels))))


def pose_corrections(T_before: FloatArray, T_after: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Per pose: translation change (m) and rotation angle of ``R_before^T R_after`` (deg)."""
    dt = np.linalg.norm(T_after[:, :3, 3] - T_before[:, :3, 3], axis=1)
    R = np.einsum("nji,njk->nik", T_before[:, :3, :3], T_after[:, :3, :3])
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    return dt, np.degrees(np.arccos(cos))


def anchor_to_log(T_ref: FloatArray, T_log: FloatArray) -> FloatArray:
    """Move the refined poses rigidly, ``G @ T_ref``, to agree best with the logged ones.

    The rotation of G is the chordal L2 mean of ``R_log_i R_ref_i^T`` (the
    projection of their sum onto SO(3)): the logged attitude carries gravity
    (accelerometers), far better than a tilt fitted to drifting positions.
    The translation then minimises ``sum |R p_ref_i + t - p_log_i|^2``:
    ``t = mean(p_log - R p_ref)``.
    """
    M = np.einsum("nij,nkj->ik", T_log[:, :3, :3], T_ref[:, :3, :3])
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    t = np.mean(T_log[:, :3, 3] - T_ref[:, :3, 3] @ R.T, axis=0)
    G = np.eye(4)
    G[:3, :3], G[:3, 3] = R, t
    return np.asarray(G @ T_ref)


def candidate_pairs(T_w_c: FloatArray, neighbours: int, loop_distance: float, loop_angle_deg: float,
                    max_loops_per_frame: int) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """Pairs (i, j), i < j, to register: the chain (j - i <= ``neighbours``) and the loop pairs.

    A loop pair has camera centres within ``loop_distance`` (m) and optical
    axes within ``loop_angle_deg``, and is not a chain pair; each frame gets
    at most ``max_loops_per_frame`` of them, the closest first.
    """
    n = len(T_w_c)
    chain = [(i, j) for i in range(n) for j in range(i + 1, min(n, i + neighbours + 1))]
    c = T_w_c[:, :3, 3]
    z = T_w_c[:, :3, 2]
    d = np.linalg.norm(c[:, None] - c[None], axis=2)
    idx = np.arange(n)
    ok = (d <= loop_distance) & (z @ z.T >= np.cos(np.radians(loop_angle_deg)))
    ok &= (idx[None, :] - idx[:, None]) > neighbours
    loops = set()
    for i in range(n):
        js = np.flatnonzero(ok[i])
        for j in js[np.argsort(d[i, js])][:max_loops_per_frame]:
            loops.add((i, int(j)))
    return chain, sorted(loops)


class PoseRefiner:
    """Refines the logged camera poses of a pass (see the module text for the model).

    Parameters
    ----------
    camera : CameraModel
        Intrinsics of the (registered) RGB-D frames.
    depth_min, depth_max : float
        Depth range used (m).
    max_width : int
        Frames wider than this are downsampled (by an integer factor) for odometry: speed.
    neighbours, loop_distance, loop_angle_deg, max_loops_per_frame
        Pair selection, see :func:`candidate_pairs`.
    min_fitness : float
        Odometry results with a smaller share of corresponding pixels are rejected.
    max_correction, max_correction_deg : float
        A neighbour pair's relative pose moved by more than this (m, deg) from the logged one is rejected.
    loop_tolerance, loop_tolerance_deg : float
        A loop pair must agree this well (m, deg) with the poses refined from neighbour pairs,
        unless it joins two parts those left apart (then ``max_correction``: :meth:`_split_loops`).
    log_rotation_std_deg : float or None
        Std (deg) of the logged relative rotation between consecutive frames:
        the attitude of a flight controller comes from its gyros and is
        locally far better than its position (GPS), so consecutive frames get
        an edge holding the logged relative rotation with information
        ``1/s^2`` on rotation and none on translation. None: no such edges.
    prior_translation_std, prior_rotation_std_deg : float
        Std of the priors tying each frame to its logged pose (m, deg). The
        translation prior only fixes the graph's gauge: placement comes from
        :func:`anchor_to_log`; realistic values (0.3 m) bend a long chain
        towards the drifting log (measured 3.6 cm on the simulator's pass
        with exact odometry edges). The rotation prior is the log's attitude
        accuracy (0.5 deg): odometry's relative rotations are worse than the
        log's and, chained, bend the pass by degrees (see the module text).
    outlier_translation, outlier_rotation_deg : float
        A pair whose odometry result the graph's solution disagrees with by
        more than this (m, deg) is registered again from the solution
        (:meth:`_solve_consistent`). Measured on blender_field scripted
        at ``--seed 0`` (per-frame point error after a rigid fit, p90): 4 cm
        / 2 deg gave 1.5-1.8 cm on targets 15 and 17; 3 cm / 1 deg 15 cm on
        target 15 (pairs dropped that held its pass together); 7 cm / 3 deg
        kept three frames of target 15 joined 0.5 m off by a wrong pair.
    max_outlier_rounds : int
        Solves after the first, at most.
    min_bridged_frames : int
        A disagreeing pair that alone joins two parts of the pass, each of
        at least this many frames, is kept (see :meth:`_solve_consistent`).
    """

    def __init__(self, camera: CameraModel, depth_min: float, depth_max: float, max_width: int = 320,
                 neighbours: int = 2, loop_distance: float = 1.5, loop_angle_deg: float = 35.0,
                 max_loops_per_frame: int = 2, min_fitness: float = 0.3, max_correction: float = 0.5,
                 max_correction_deg: float = 10.0, prior_translation_std: float = 10.0,
                 prior_rotation_std_deg: float = 0.5, loop_tolerance: float = 0.15,
                 loop_tolerance_deg: float = 3.0, log_rotation_std_deg: float | None = 0.1,
                 outlier_translation: float = 0.04, outlier_rotation_deg: float = 2.0,
                 max_outlier_rounds: int = 10, min_bridged_frames: int = 10) -> None:
        self.camera = camera
        self.depth_min, self.depth_max = depth_min, depth_max
        self.factor = max(1, int(np.ceil(camera.width / max_width)))
        self.neighbours = neighbours
        self.loop_distance, self.loop_angle_deg = loop_distance, loop_angle_deg
        self.max_loops_per_frame = max_loops_per_frame
        self.min_fitness = min_fitness
        self.max_correction, self.max_correction_deg = max_correction, max_correction_deg
        self.prior_t, self.prior_r = prior_translation_std, np.radians(prior_rotation_std_deg)
        self.loop_tolerance, self.loop_tolerance_deg = loop_tolerance, loop_tolerance_deg
        self.log_rotation_std = None if log_rotation_std_deg is None else np.radians(log_rotation_std_deg)
        self.outlier_translation, self.outlier_rotation_deg = outlier_translation, outlier_rotation_deg
        self.max_outlier_rounds = max_outlier_rounds
        self.min_bridged_frames = min_bridged_frames

    def _small(self, color: NDArray[np.uint8], depth: NDArray[np.floating]) -> tuple[FloatArray, FloatArray]:
        f = self.factor
        d = clean_depth(depth, self.depth_min, self.depth_max)
        c = np.asarray(color, dtype=np.float32) * np.float32(1.0 / 255.0)
        if f > 1:
            h, w = (d.shape[0] // f) * f, (d.shape[1] // f) * f
            # Nearest sampling for depth: averaging would invent depth at edges.
            d = d[f // 2:h:f, f // 2:w:f]
            c = c[:h, :w].reshape(h // f, f, w // f, f, 3).mean(axis=(1, 3))
        return np.ascontiguousarray(c, dtype=np.float32), np.ascontiguousarray(d, dtype=np.float32)

    def _intrinsics(self) -> FloatArray:
        f = self.factor
        K = np.asarray(self.camera.K, dtype=np.float64).copy()
        if f > 1:
            # Pixel i of the small image is pixel f*i + f//2 of the full one.
            K[0, 0] /= f
            K[1, 1] /= f
            K[0, 2] = (K[0, 2] - f // 2) / f
            K[1, 2] = (K[1, 2] - f // 2) / f
        small = CameraModel(K, self.camera.width // f, self.camera.height // f)
        return open3d_intrinsics(small)

    def _register(self, imgs: list[Any], K: Any, T_init: FloatArray, pairs: list[tuple[int, int]],
                  max_dt: float, max_dr_deg: float) -> list[_Odometry]:
        """RGB-D odometry of ``pairs`` started from the relative poses of ``T_init``: the results kept.

        A result is kept when its fitness is at least ``min_fitness`` and it
        moved the start by at most ``max_dt`` (m) and ``max_dr_deg``.
        """
        import open3d as o3d

        odo = o3d.t.pipelines.odometry
        criteria = [odo.OdometryConvergenceCriteria(20), odo.OdometryConvergenceCriteria(10),
                    odo.OdometryConvergenceCriteria(5)]
        kept: list[_Odometry] = []
        for i, j in pairs:
            init = invert(T_init[j]) @ T_init[i]  # source i -> target j
            try:
                res = odo.rgbd_odometry_multi_scale(
                    imgs[i], imgs[j], K, to_tensor(init), 1.0, self.depth_max, criteria, odo.Method.Hybrid)
            except RuntimeError:
                continue
            T_ji = res.transformation.numpy().astype(np.float64)
            dt, dr = pose_corrections(init[None], T_ji[None])
            if (not np.all(np.isfinite(T_ji)) or res.fitness < self.min_fitness
                    or dt[0] > max_dt or dr[0] > max_dr_deg):
                continue
            info = odo.compute_odometry_information_matrix(
                imgs[i].depth, imgs[j].depth, K, to_tensor(T_ji), 0.07, 1.0, self.depth_max).numpy()
            kept.append(_Odometry(i, j, T_ji, info.astype(np.float64)))
        return kept

    def _solve(self, T_log: FloatArray, rotation_pairs: list[tuple[int, int]],
               odometry: list[_Odometry]) -> FloatArray:
        """Levenberg-Marquardt over the pose graph (anchor node 0 fixed, see the module text); the frames' poses."""
        import open3d as o3d

        reg = o3d.pipelines.registration
        n = len(T_log)
        graph = reg.PoseGraph()
        graph.nodes.append(reg.PoseGraphNode(np.eye(4)))  # node 0: the world anchor, fixed
        prior_info = np.diag([1 / self.prior_r ** 2] * 3 + [1 / self.prior_t ** 2] * 3)
        for i in range(n):
            graph.nodes.append(reg.PoseGraphNode(T_log[i]))
            graph.edges.append(reg.PoseGraphEdge(i + 1, 0, T_log[i], prior_info, uncertain=False))
        if self.log_rotation_std is not None:
            rot_info = np.diag([1 / self.log_rotation_std ** 2] * 3 + [0.0] * 3)
            for i, j in rotation_pairs:
                graph.edges.append(reg.PoseGraphEdge(i + 1, j + 1, invert(T_log[j]) @ T_log[i], rot_info,
                                                     uncertain=False))
        for e in odometry:
            graph.edges.append(reg.PoseGraphEdge(e.i + 1, e.j + 1, e.T_ji, e.information, uncertain=False))
        option = reg.GlobalOptimizationOption(max_correspondence_distance=0.07, edge_prune_threshold=0.25,
                                              preference_loop_closure=1.0, reference_node=0)
        with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
            reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(),
                                    reg.GlobalOptimizationConvergenceCriteria(), option)
        anchor = invert(np.asarray(graph.nodes[0].pose))
        return np.array([anchor @ np.asarray(graph.nodes[i + 1].pose) for i in range(n)])

    def _solve_consistent(self, imgs: list[Any], K: Any, T_log: FloatArray, rotation_pairs: list[tuple[int, int]],
                          odometry: list[_Odometry]) -> tuple[FloatArray, list[_Odometry]]:
        """Solve; register again, from the solution, the pairs it disagrees with; solve again, until all agree.

        An odometry result started decimetres off (the log's drift between
        the frames) can converge a few centimetres and degrees wrong; kept,
        it bends the pass, and two passes of one target land 5-10 cm apart
        (a doubled surface). The solution of all the edges is much nearer
        the truth than such a start, so the pair is registered again from
        the solution's relative pose (once; within ``loop_tolerance`` of it)
        and the graph solved again; a pair still disagreeing after that is
        dropped, unless it alone joins two parts of the pass of at least
        ``min_bridged_frames`` each (then its last result is kept).
        Disagreement: ``max(|dt| / outlier_translation, angle /
        outlier_rotation_deg)`` of ``T_ji^-1 T_j^-1 T_i``; above 1 is
        disagreeing.
        """
        T = self._solve(T_log, rotation_pairs, odometry)
        tried: set[tuple[int, int]] = set()
        dropped: dict[tuple[int, int], _Odometry] = {}
        for _ in range(self.max_outlier_rounds):
            bad = self._disagreement(T, odometry) > 1.0
            if not bad.any():
                break
            retry = [(e.i, e.j) for e, b in zip(odometry, bad, strict=True) if b and (e.i, e.j) not in tried]
            tried.update(retry)
            again = self._register(imgs, K, T, retry, self.loop_tolerance, self.loop_tolerance_deg)
            dropped.update({(e.i, e.j): e for e, b in zip(odometry, bad, strict=True) if b})
            odometry = [e for e, b in zip(odometry, bad, strict=True) if not b] + again
            for e in again:
                dropped.pop((e.i, e.j), None)
            T = self._solve(T_log, rotation_pairs, odometry)
        bridges = _bridging(len(T_log), odometry, list(dropped.values()), self.min_bridged_frames)
        if bridges:
            # A pair that alone ties a large part of the pass to the rest disagrees only with the
            # log's rotations; dropped, that part is left out of the fusion (measured: a closed-loop
            # target lost 50 of its 179 frames, and its contact). Small parts are let go: one such
            # pair joined three frames 0.5 m off, a doubled surface.
            odometry = odometry + bridges
            T = self._solve(T_log, rotation_pairs, odometry)
        return T, odometry

    def _split_loops(self, labels: NDArray[np.int64], loops: list[tuple[int, int]]
                     ) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
        """``loops`` split into those held to ``loop_tolerance`` and those joining two parts stage 1 left apart.

        ``labels`` is each frame's part after stage 1 (:func:`components`).
        Stage 1 can leave a pass in parts, each of at least
        ``min_bridged_frames``: a circle whose depth is mostly beyond
        ``depth_max`` fails the fitness gate frame after frame and cuts the
        chain (measured: a closed-loop pass's top circle at 6.5 m, 21 % valid
        depth, left its base circle, 122 of 256 frames, out of the fusion, and
        the rock without its seat). Between such parts the stage-1 poses are
        the log's, so a loop pair joining them is held, as a chain pair is, to
        ``max_correction`` (and kept only with others: :meth:`_supported`);
        smaller parts keep ``loop_tolerance`` (one loose pair could join a few
        frames decimetres off).
        """
        big = np.bincount(labels)[labels] >= self.min_bridged_frames
        across = [(i, j) for i, j in loops if labels[i] != labels[j] and big[i] and big[j]]
        joined = set(across)
        return [p for p in loops if p not in joined], across

    def _supported(self, labels: NDArray[np.int64], joins: list[_Odometry]) -> list[_Odometry]:
        """Those of ``joins`` between two parts that kept results tie at ``min_bridged_frames`` frames of each.

        Where only one view pair joins two parts, nothing can tell a result
        that converged wrong: measured on a closed-loop pass, two such pairs
        (adjacent frames) joined its base circle 0.33 m off the circle above,
        a doubled rock whose alpha came out 9.5 deg low; where the results
        span many frames of both parts, one that converged wrong disagrees
        with the others and :meth:`_solve_consistent` drops it.
        """
        keys = [tuple(sorted((int(labels[e.i]), int(labels[e.j])))) for e in joins]
        sides: dict[tuple[int, ...], dict[int, set[int]]] = {}
        for e, key in zip(joins, keys, strict=True):
            side = sides.setdefault(key, {k: set() for k in key})
            side[int(labels[e.i])].add(e.i)
            side[int(labels[e.j])].add(e.j)
        ok = {k for k, side in sides.items() if min(len(f) for f in side.values()) >= self.min_bridged_frames}
        return [e for e, key in zip(joins, keys, strict=True) if key in ok]

    def _disagreement(self, T: FloatArray, odometry: list[_Odometry]) -> FloatArray:
        if not odometry:
            return np.zeros(0)
        E = np.array([invert(e.T_ji) @ invert(T[e.j]) @ T[e.i] for e in odometry])
        dt, dr = pose_corrections(np.broadcast_to(np.eye(4), E.shape), E)
        return np.asarray(np.maximum(dt / self.outlier_translation, dr / self.outlier_rotation_deg))

    def step(self, colors: list[NDArray[np.uint8]], depths: list[NDArray[np.floating]],
             T_w_c: FloatArray) -> RefinementResult:
        """Refine the poses (N, 4, 4) of the frames ``colors[i]``, ``depths[i]``."""
        import open3d as o3d

        n = len(T_w_c)
        T_log = np.asarray(T_w_c, dtype=np.float64)
        if n < 2:
            return RefinementResult(T_log.copy(), np.zeros(n), np.zeros(n), 0, 0, np.ones(n, dtype=bool))
        K = to_tensor(self._intrinsics())
        imgs = []
        for c, d in zip(colors, depths, strict=True):
            cs, ds = self._small(c, d)
            imgs.append(o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(to_tensor(cs)),
                                                 o3d.t.geometry.Image(to_tensor(ds))))
        chain, loops = candidate_pairs(T_log, self.neighbours, self.loop_distance, self.loop_angle_deg,
                                       self.max_loops_per_frame)
        rotation_pairs = [(i, j) for i, j in chain if j == i + 1]
        # Stage 1: neighbours in time, started from the logged relative poses
        # (drift between them is small). Stage 2: loop pairs, started from the
        # stage-1 poses, because the log's drift between passes that are far
        # apart in time (decimetres) is beyond odometry's basin of convergence;
        # a loop result must agree with stage 1 to within loop_tolerance (between parts stage 1
        # left apart, where stage 1 is the log: max_correction, see _split_loops).
        odometry = self._register(imgs, K, T_log, chain, self.max_correction, self.max_correction_deg)
        T_mid, odometry = self._solve_consistent(imgs, K, T_log, rotation_pairs, odometry) if odometry else (T_log, [])
        labels = components(n, [(e.i, e.j) for e in odometry])
        within, across = self._split_loops(labels, loops)
        looped = self._register(imgs, K, T_mid, within, self.loop_tolerance, self.loop_tolerance_deg)
        looped += self._supported(labels, self._register(imgs, K, T_mid, across, self.max_correction,
                                                         self.max_correction_deg))
        T_opt, odometry = self._solve_consistent(imgs, K, T_log, rotation_pairs, odometry + looped) if looped else (
            T_mid, odometry)
        n_edges, n_rejected = len(odometry), len(chain) + len(loops) - len(odometry)
        T_ref = anchor_to_log(T_opt, T_log)
        dt, dr = pose_corrections(T_log, T_ref)
        return RefinementResult(T_ref, dt, dr, n_edges, n_rejected,
                                largest_component(n, [(e.i, e.j) for e in odometry]))
