"""What the report reads from a RUN folder, gathered into plain data.

The RUN is opened with :func:`pbrcli.pipeline.run_folder.load_run` (which
refuses another layout version). Each target's reconstruction, when
``pbrmap reconstruct`` made one, is ``RUN/reconstructions/<id>/`` with
``dense.ply``, ``compact.ply``, ``compact.laz`` and ``reconstruction.json``;
the analysis uses the densest cloud there is (dense, then compact PLY, then
LAZ), thinned to ``analysis_voxel`` so that a huge dense cloud stays quick.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.errors import PbrmapError
from pbrcli.pipeline.run_folder import RunFolder

FloatArray = NDArray[np.float64]

#: States in which a target counts as a PBR the survey found (a row of the table).
PBR_STATES = ("converged", "mapped")
CLOUD_FILES = ("dense.ply", "compact.ply", "compact.laz")


@dataclass(frozen=True)
class Reconstruction:
    """One target's reconstruction folder as found on disk.

    ``files`` maps file names present (``dense.ply`` ...) to their path
    relative to ``RUN/report/`` (for links). ``info`` is reconstruction.json
    (empty when absent). ``status`` is ``"reconstructed"`` or ``"not
    reconstructed"`` with ``reason`` (reconstruction.json's own reason when
    it says ``status: failed``, as ``pbrmap reconstruct`` writes).
    """

    folder: Path
    files: dict[str, str]
    info: dict[str, Any]
    status: str
    reason: str

    @property
    def completeness(self) -> float | None:
        """Share of the rock surface reconstructed, when reconstruction.json says it."""
        for source in (self.info, self.info.get("quality") or {}):
            if isinstance(source, dict):
                v = source.get("completeness")
                if isinstance(v, int | float) and not isinstance(v, bool):
                    return float(v)
        return None


@dataclass(frozen=True)
class TargetInput:
    """A target record (targets.json) and its reconstruction."""

    id: int
    record: dict[str, Any]
    reconstruction: Reconstruction

    @property
    def state(self) -> str:
        """The target's final state."""
        return str(self.record.get("state", "unknown"))

    @property
    def centre(self) -> FloatArray:
        """The target's points centre (m, world ENU)."""
        c = self.record.get("centre") or [float("nan")] * 3
        return np.asarray(c, dtype=float)

    @property
    def axis_xy(self) -> FloatArray | None:
        """The b-cylinder axis (m), when the target has one."""
        bc = self.record.get("b_cylinder")
        if isinstance(bc, dict) and "centre" in bc:
            return np.asarray(bc["centre"], dtype=float)[:2]
        return None

    @property
    def n_frames(self) -> int:
        """How many frames saw the target (associated boxes)."""
        return len(self.record.get("observations") or [])

    @property
    def is_pbr(self) -> bool:
        """A PBR the survey found: converged or mapped, not a duplicate, or reconstructed."""
        if self.record.get("duplicate_of") is not None:
            return False
        return self.state in PBR_STATES or self.reconstruction.status == "reconstructed"


@dataclass(frozen=True)
class RunInput:
    """Everything the report needs from one RUN folder."""

    path: Path
    info: dict[str, Any]
    targets: list[TargetInput]
    poses: FloatArray
    config_toml: str
    events_by_kind: dict[str, int] = field(default_factory=dict)

    @property
    def start(self) -> float:
        """Log time of the start of the replay (s)."""
        v = self.info.get("start")
        if isinstance(v, int | float):
            return float(v)
        return float(self.poses[0, 0]) if len(self.poses) else 0.0


def _reconstruction(run_path: Path, target_id: int, record: dict[str, Any]) -> Reconstruction:
    folder = run_path / "reconstructions" / str(target_id)
    files = {name: f"../reconstructions/{target_id}/{name}" for name in CLOUD_FILES if (folder / name).is_file()}
    info: dict[str, Any] = {}
    meta = folder / "reconstruction.json"
    if meta.is_file():
        try:
            loaded = json.loads(meta.read_text(encoding="utf-8"))
            info = loaded if isinstance(loaded, dict) else {}
        except (json.JSONDecodeError, UnicodeDecodeError):
            info = {"status": "damaged", "reason": "reconstruction.json is not valid JSON"}
    failed = info.get("status") not in (None, "ok")
    if files and not failed:
        return Reconstruction(folder, files, info, "reconstructed", "")
    if info.get("reason"):
        reason = str(info["reason"])
    elif failed:
        reason = f"reconstruction ended with status {info.get('status')!r}"
    elif not (run_path / "reconstructions").is_dir():
        reason = "pbrmap reconstruct has not been run on this RUN"
    elif str(record.get("state")) not in PBR_STATES:
        reason = f"target ended {record.get('state', 'unknown')}: only converged targets are reconstructed"
    else:
        reason = "no reconstruction was made for this target"
    return Reconstruction(folder, files, info, "not reconstructed", reason)


def read_run(run: RunFolder) -> RunInput:
    """Gather run.json, targets, poses, config text, event counts and reconstructions."""
    poses = run.poses() if (run.path / "poses.npy").is_file() else np.zeros((0, 8))
    cfg_path = run.path / "config.toml"
    config_toml = cfg_path.read_text(encoding="utf-8") if cfg_path.is_file() else ""
    counts: dict[str, int] = {}
    if (run.path / "events.jsonl").is_file():
        for ev in run.events():
            kind = str(ev.get("kind", "?"))
            counts[kind] = counts.get(kind, 0) + 1
    targets = []
    for rec in sorted(run.targets, key=lambda r: int(r.get("id", 0))):
        tid = int(rec["id"])
        targets.append(TargetInput(tid, rec, _reconstruction(run.path, tid, rec)))
    return RunInput(run.path, run.info, targets, poses, config_toml, counts)


def load_cloud(rec: Reconstruction, analysis_voxel: float, max_points: int | None = None) -> tuple[FloatArray, float]:
    """The densest cloud of a reconstruction (m, world ENU) thinned to one point per voxel, and that voxel (m).

    The voxel is ``analysis_voxel``, or larger when that leaves more than
    ``max_points`` points: a surface's point count falls with the square of
    the voxel, so it grows by ``sqrt(n / max_points)`` (5 % more each further
    try) until the count fits. The analysis needs about 2 kB a point (measured:
    1.05 GB peak for the sample's 357 000); a badly converged target whose
    b-cylinder spans 10 m gave a 9.3 million point cloud whose analysis was
    killed for memory at 19 GB.
    """
    from pbrcli.io.clouds import read_laz, read_ply

    for name in CLOUD_FILES:
        if name in rec.files:
            path = rec.folder / name
            try:
                pts = (read_laz(path) if name.endswith(".laz") else read_ply(path)).points
            except PbrmapError:
                continue
            if len(pts):
                voxel = analysis_voxel
                thin = voxel_thin(pts, voxel)
                while max_points is not None and len(thin) > max_points:
                    voxel *= float(np.sqrt(len(thin) / max_points)) * 1.05
                    thin = voxel_thin(pts, voxel)
                return thin, voxel
    return np.zeros((0, 3)), analysis_voxel


def voxel_thin(points: FloatArray, voxel: float) -> FloatArray:
    """One point per occupied cube of side ``voxel`` (m): the mean of the points in it."""
    pts = np.asarray(points, dtype=float)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0 or voxel <= 0:
        return pts
    keys = np.floor((pts - pts.min(axis=0)) / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, pts)
    return np.asarray(sums / counts[:, None])
