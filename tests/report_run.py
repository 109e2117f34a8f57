"""Hand-made RUN folders (docs/run-folder.md layout) with synthetic PBR reconstructions, for report tests."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from analysis_shapes import box, cone, cylinder, sample_cloud, tilted_box

from pbrcli.config import Config
from pbrcli.io.atomic import write_json
from pbrcli.io.clouds import Cloud, write_laz, write_ply
from pbrcli.pipeline.run_folder import RunWriter
from pbrcli.report.inputs import voxel_thin


@dataclass(frozen=True)
class FakePbr:
    """A synthetic rock placed at ``xy`` (m), with its final state and whether it was reconstructed."""

    id: int
    vertices: np.ndarray
    xy: tuple[float, float]
    state: str = "mapped"
    reconstructed: bool = True


SEVEN = (
    FakePbr(1, box(0.5, 0.5, 1.5), (10.0, 12.0)),
    FakePbr(2, cylinder(0.3, 1.0, 64), (25.0, 8.0)),
    FakePbr(3, cone(0.4, 1.2, 64), (40.0, 15.0)),
    FakePbr(4, tilted_box(0.6, 0.4, 1.2, 15.0, 0.1), (18.0, 30.0)),
    FakePbr(5, box(0.8, 0.6, 1.0), (33.0, 32.0)),
    FakePbr(6, cylinder(0.45, 1.4, 64), (48.0, 28.0)),
    FakePbr(7, box(0.4, 0.7, 1.2), (5.0, 40.0)),
)


def make_run(folder: Path, pbrs: tuple[FakePbr, ...] = SEVEN, gps: bool = True,
             extra_targets: int = 2, spacing: float = 0.015) -> Path:
    """Write a complete RUN folder with ``pbrs`` and a few unconverged targets."""
    rng = np.random.default_rng(7)
    targets = []
    with RunWriter(folder) as w:
        w.write_config(Config())
        t = 0.0
        for k, y in enumerate(np.arange(0.0, 50.0, 10.0)):  # lawn-mower lines
            xs = np.linspace(0.0, 55.0, 56) if k % 2 == 0 else np.linspace(55.0, 0.0, 56)
            for x in xs:
                w.poses.add(t, np.array([x, y, 15.0]), np.array([0.0, 0.0, 0.0, 1.0]))
                t += 1.0
        end = t
        for p in pbrs:
            centre = [p.xy[0], p.xy[1], 0.6]
            states = [{"t": 5.0 * p.id, "state": "tracking"}, {"t": 5.0 * p.id + 8, "state": "converging"}]
            if p.state in ("converged", "mapped"):
                states.append({"t": 5.0 * p.id + 20, "state": "converged"})
            if p.state == "mapped":
                states.append({"t": 5.0 * p.id + 60, "state": "mapped"})
            obs = [{"t": 5.0 * p.id + 0.5 * i, "box": [10, 10, 50, 80], "track_id": p.id} for i in range(40)]
            targets.append({
                "id": p.id, "state": p.state, "states": states, "created_t": 5.0 * p.id,
                "last_update_t": 5.0 * p.id + 20, "n_updates": 12, "centre": centre,
                "covariance": np.eye(3).tolist(), "entropy": 2.0, "kld": 0.005,
                "b_cylinder": {"centre": list(p.xy), "z_min": 0.0, "z_max": 1.6, "radius": 0.6},
                "observations": obs, "points_file": w.write_points(p.id, rng.normal(centre, 0.2, (50, 3))),
                "duplicate_of": None,
            })
        for j in range(extra_targets):
            tid = 100 + j
            targets.append({
                "id": tid, "state": "deregistered", "states": [{"t": 3.0 + j, "state": "tracking"},
                                                                {"t": 9.0 + j, "state": "deregistered"}],
                "created_t": 3.0 + j, "last_update_t": 6.0 + j, "n_updates": 2, "centre": [30.0 + 5 * j, 45.0, 0.5],
                "covariance": np.eye(3).tolist(), "entropy": 4.0, "kld": 1.0, "b_cylinder": None,
                "observations": [{"t": 3.0 + j, "box": [0, 0, 5, 5], "track_id": 50 + j}],
                "points_file": w.write_points(tid, np.zeros((5, 3))), "duplicate_of": None,
            })
        info = {
            "pbrmap_version": "0.1.0", "log": {"paths": [str(folder / "flight.bag")], "sha256": "0" * 64,
                                                "storage": "ros1"},
            "roles": {"pose": "/mavros/local_position/pose"}, "camera": None, "T_b_c": np.eye(4).tolist(),
            "T_b_c_source": "config",
            "gps_origin": {"latitude": 34.6, "longitude": -112.4, "altitude": 1600.0} if gps else None,
            "ground_z": 0.0, "start": 0.0, "end": end, "seed": 0,
            "summary": {"frames_used": 100, "frames_skipped": {}, "targets_by_state": {}},
        }
        w.events.add({"t": 1.0, "kind": "target_created", "id": 1})
        w.finish(info, targets)
    for p in pbrs:
        if not p.reconstructed:
            continue
        cloud = sample_cloud(p.vertices, rng, rock_spacing=spacing, ground_spacing=2 * spacing, ground_margin=1.0,
                             offset=np.array([p.xy[0], p.xy[1], 0.0]))
        rec = folder / "reconstructions" / str(p.id)
        write_ply(rec / "dense.ply", Cloud(cloud))
        compact = voxel_thin(cloud, 0.05)
        write_ply(rec / "compact.ply", Cloud(compact))
        write_laz(rec / "compact.laz", Cloud(compact))
        write_json(rec / "reconstruction.json", {"completeness": 0.93, "n_frames": 40})
    return folder
