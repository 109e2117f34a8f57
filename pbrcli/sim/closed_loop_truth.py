"""The ground truth of a closed-loop flight: the world's truth plus what was flown and decided.

The same files as the scripted survey's (:mod:`pbrcli.sim.survey`): the
truth JSON, one PLY mesh per PBR (rock with pedestal, and rock alone) and the
true trajectory ``<truth>.poses.npy`` (N, 8: t s, x, y, z m, qx, qy, qz, qw),
with ``flight`` listing the segments actually flown and ``closed_loop`` the
supervisor's outcome (decisions file, mapped and dropped targets).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.config import Config
from pbrcli.geometry.camera import CameraModel
from pbrcli.io.atomic import atomic_open, write_json
from pbrcli.sim.survey import _combined, write_mesh_ply
from pbrcli.sim.truth import log_sha256
from pbrcli.sim.world import World

FloatArray = NDArray[np.float64]


def write_closed_loop_truth(truth: dict[str, Any], world: World, flown: list[dict[str, Any]], log_path: Path,
                            truth_path: Path, fmt: str, true_poses: FloatArray, camera: CameraModel, cfg: Config,
                            detector: dict[str, Any], closed_loop: dict[str, Any],
                            frame_t: list[float], frame_boxes: list[FloatArray]) -> None:
    """Write the truth JSON (atomically), the meshes and the true trajectory beside it.

    ``flown`` are the flight's segment records (kind, target, t_start, t_end
    in log time s), ``true_poses`` (N, 8) the true trajectory, ``detector``
    the detector model's measured figures, ``closed_loop`` the outcome;
    ``frame_t`` (F,) s and ``frame_boxes`` (F of (B_i, 4) px) the true PBR boxes
    of each detection message, written as the scripted survey writes them
    (``<truth>.boxes.npz``: ``t``, ``offsets`` (F + 1,) into ``boxes``) for evaluate.
    """
    stem = truth_path.name[:-5] if truth_path.name.endswith(".json") else truth_path.name
    mesh_dir = truth_path.parent / f"{stem}.meshes"
    for p, rec in zip(world.pbrs, truth["pbrs"], strict=True):
        write_mesh_ply(mesh_dir / f"pbr_{p.index}_rock.ply", p.rock)
        write_mesh_ply(mesh_dir / f"pbr_{p.index}.ply", _combined(p.rock, p.pedestal))
        rec["mesh_file"] = f"{stem}.meshes/pbr_{p.index}.ply"
        rec["rock_mesh_file"] = f"{stem}.meshes/pbr_{p.index}_rock.ply"
    with atomic_open(truth_path.parent / f"{stem}.poses.npy", "wb") as fh:
        np.save(fh, np.asarray(true_poses, dtype=float), allow_pickle=False)
    truth["trajectory_file"] = f"{stem}.poses.npy"
    offsets = np.concatenate([[0], np.cumsum([len(b) for b in frame_boxes])]).astype(np.int64)
    boxes = np.concatenate([*frame_boxes, np.zeros((0, 4))]).astype(np.float64)
    with atomic_open(truth_path.parent / f"{stem}.boxes.npz", "wb") as fh:
        np.savez(fh, t=np.asarray(frame_t, dtype=np.float64), offsets=offsets, boxes=boxes)
    truth["detection_frames_file"] = f"{stem}.boxes.npz"
    truth["log"] = {"path": log_path.name, "format": fmt, "sha256": log_sha256(log_path),
                    "start": float(true_poses[0, 0]), "end": float(true_poses[-1, 0])}
    truth["camera"] = {"K": np.asarray(camera.K).round(9).tolist(), "width": camera.width, "height": camera.height,
                       "T_b_c_translation": list(cfg.camera.extrinsic_translation),
                       "T_b_c_quaternion": list(cfg.camera.extrinsic_quaternion)}
    truth["flight"] = flown
    truth["detector"] = detector
    truth["closed_loop"] = closed_loop
    write_json(truth_path, truth)
