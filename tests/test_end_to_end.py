"""End to end on a simulated survey: simulate -> replay -> reconstruct -> report, against the truth.

The survey is the shipped ``granite_dells`` scenario (the sample log's world:
one PBR on a pedestal, two boulders) flown by the simulator's scripted
flight with the paper's worst-case detector model (precision 88.7 %, recall
78.3 %) and the default pose error. The log, RUN, reconstruction and report
are made once per session (about two minutes on the shared 2-core machine).

Checked per PBR: replay finds it and its target converges (issue 4); targets
not on a PBR end deregistered; the reconstruction's accuracy and
completeness against the true meshes (issue 6), both where pbrmap put the
cloud (georeferenced) and after a rigid fit that separates shape from
placement; the report's alpha against the true one (issue 7).

Where an aim of the issues is not reached the test asserts the achieved
level with a margin and says so (docs/end-to-end.md).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pbrcli.config import Config

pytestmark = pytest.mark.slow

MATCH_M = 1.5  # a target lies on a PBR when its centre is this close (horizontally) to the true centre


@dataclass(frozen=True)
class Chain:
    """What the session's simulate -> replay -> reconstruct -> report chain produced."""

    root: Path
    run: Path
    truth: dict[str, Any]
    targets: list[dict[str, Any]]
    fragility: dict[str, Any]
    world: Any


@pytest.fixture(scope="session")
def chain(tmp_path_factory: pytest.TempPathFactory) -> Chain:
    from pbrcli.pipeline.source import replay_log
    from pbrcli.reconstruction.run import reconstruct_run
    from pbrcli.report.build import build_report
    from pbrcli.sim.scenario import load_scenario
    from pbrcli.sim.survey import simulate
    from pbrcli.sim.world import build_world

    root = tmp_path_factory.mktemp("e2e")
    cfg = Config()
    sc = load_scenario("granite_dells")
    result = simulate(sc, cfg, root / "survey.bag")
    replay_log([result.log], root / "RUN", cfg, record=False)
    reconstruct_run(root / "RUN", cfg, n_jobs=2, progress=False)
    build_report(root / "RUN", cfg)
    truth = json.loads(Path(result.truth).read_text())
    targets = json.loads((root / "RUN" / "targets.json").read_text())["targets"]
    fragility = json.loads((root / "RUN" / "report" / "fragility.json").read_text())
    return Chain(root, root / "RUN", truth, targets, fragility, build_world(sc))


def _horizontal(a: Any, b: Any) -> float:
    return float(np.hypot(a[0] - b[0], a[1] - b[1]))


def _target_of(chain: Chain, pbr: dict[str, Any]) -> dict[str, Any]:
    """The converged or mapped target over a true PBR (the nearest, horizontally)."""
    done = [t for t in chain.targets if t["state"] in ("converged", "mapped")]
    assert done, [(t["id"], t["state"]) for t in chain.targets]
    best = min(done, key=lambda t: _horizontal(t["centre"], pbr["centre"]))
    assert _horizontal(best["centre"], pbr["centre"]) < MATCH_M, (pbr["id"], best["centre"], pbr["centre"])
    return best


def test_every_pbr_is_found_converges_and_is_mapped(chain: Chain) -> None:
    assert chain.truth["detector"]["precision"] == pytest.approx(0.887, abs=0.03)  # the worst-case model
    for pbr in chain.truth["pbrs"]:
        t = _target_of(chain, pbr)
        states = [s["state"] if isinstance(s, dict) else s[1] for s in t["states"]]
        assert "converged" in states and t["state"] == "mapped", (t["id"], states)
        # horizontal placement: the particle cloud's mean over the rock
        assert _horizontal(t["centre"], pbr["centre"]) < 0.5


def test_targets_not_on_a_pbr_are_deregistered(chain: Chain) -> None:
    centres = [p["centre"] for p in chain.truth["pbrs"]]
    off = [t for t in chain.targets if min(_horizontal(t["centre"], c) for c in centres) > MATCH_M]
    for t in off:
        assert t["state"] == "deregistered", (t["id"], t["state"], t["centre"])
    # and at most one mapped target per PBR (no duplicate reconstructions)
    mapped = [t for t in chain.targets if t["state"] == "mapped"]
    assert len(mapped) == len(centres)


def _quality(chain: Chain, index: int, target_id: int) -> tuple[Any, Any, float]:
    from pbrcli.geometry.se3 import transform_points
    from pbrcli.io.clouds import read_ply
    from pbrcli.reconstruction.quality import align_to_mesh, measure

    world = chain.world
    pbr = world.pbrs[index]
    parts = [world.terrain, pbr.pedestal, pbr.rock]
    offsets = np.cumsum([0] + [len(m.vertices) for m in parts[:-1]])
    v = np.concatenate([m.vertices for m in parts])
    t = np.concatenate([m.triangles + o for m, o in zip(parts, offsets, strict=True)])
    rock = np.concatenate([np.full(len(m.triangles), k == 2) for k, m in enumerate(parts)])
    cloud = read_ply(chain.run / "reconstructions" / str(target_id) / "dense.ply").points
    r_e = float(np.max(np.hypot(*(pbr.rock.vertices[:, :2] - np.array(pbr.position)).T)))
    region = (np.array(pbr.position), r_e + 0.5)
    geo = measure(cloud, v, t, rock, pbr.contact_z, np.random.default_rng(1), region=region)
    T = align_to_mesh(cloud, v, t, np.random.default_rng(2), region=region)
    shape = measure(transform_points(T, cloud), v, t, rock, pbr.contact_z, np.random.default_rng(1), region=region)
    return geo, shape, float(np.linalg.norm(T[:3, 3]))


def test_reconstruction_accuracy_and_completeness(chain: Chain) -> None:
    """Issue 6's aims: accuracy < 1 cm, completeness > 95 %, base band > 90 %.

    Measured (granite_dells, default pose error, refinement on, the base
    circle 0.8 m above the highest ground under it with the gimbal at
    15 deg): after the rigid fit accuracy 2.3 mm, completeness 99.6 %,
    base band 98.6 %: every aim met. (Before the refinement kept the log's
    attitude, 0.5 deg prior, and left out the frames no odometry edge ties
    to the rest, 16 approach frames here: 13.2 mm; with the true poses
    0.6 mm; docs/reconstruction.md.) Without the base circle (the authors'
    plan) it was 8-9 mm, 78 %, 21 %. Georeferenced, the cloud inherits the
    log's drift (decimetres).
    """
    for k, pbr in enumerate(chain.truth["pbrs"]):
        t = _target_of(chain, pbr)
        geo, shape, moved = _quality(chain, k, t["id"])
        print(f"\nPBR {pbr['id']} (target {t['id']}): georeferenced accuracy {1000 * geo.accuracy:.1f} mm, "
              f"completeness {100 * geo.completeness:.1f} %, base band {100 * geo.base_completeness:.1f} %; "
              f"after a rigid fit (moved {moved:.3f} m): accuracy {1000 * shape.accuracy:.1f} mm, "
              f"completeness {100 * shape.completeness:.1f} %, base band {100 * shape.base_completeness:.1f} %")
        assert shape.accuracy < 0.01  # aim met
        assert geo.accuracy < 0.25  # placement: the log's drift, not fusion error
        assert moved < 0.5
        assert shape.completeness > 0.95  # aim met
        assert shape.base_completeness > 0.90  # aim met: the base circle sees the underside


def test_report_analyses_every_pbr_with_its_base_seen(chain: Chain) -> None:
    """The base circle makes the base visible, so the report analyses each rock, alpha within 3 deg.

    Issue 7's aim, held since the reconstruction is bit-reproducible
    (docs/reliability.md) and the simulator's rocks meet their seat along an
    edge (docs/simulator.md, the undercut): before it the true contact was
    defined by sub-millimetre gaps and the same log gave 11.9 to 18.9 deg
    for a truth of 14.0. Measured on this log after it: 14.2 deg for a truth
    of 13.63 (`make demo`'s chain); blender_field's scripted survey: all 7
    PBRs within 1.3 deg (tests/test_end_to_end_field.py, docs/fragility.md).
    """
    rows = {r["id"]: r for r in chain.fragility["pbrs"]}
    for pbr in chain.truth["pbrs"]:
        row = rows[_target_of(chain, pbr)["id"]]
        print(f"\nPBR {pbr['id']}: alpha {row['alpha_deg']} deg, true {pbr['alpha_deg']:.2f} deg ({row['status']}),"
              f" volume {row['volume_m3']} m^3, true {pbr['volume']:.3f}")
        assert row["status"] == "analysed" and row["alpha_deg"] is not None, row
        assert row["volume_m3"] is not None and row["toppling_acceleration_g"] is not None
        assert abs(row["volume_m3"] - pbr["volume"]) < 0.15 * pbr["volume"], (row["volume_m3"], pbr["volume"])
        assert abs(row["alpha_deg"] - pbr["alpha_deg"]) < 3.0, (row["alpha_deg"], pbr["alpha_deg"])


def test_report_files_exist_and_name_every_pbr(chain: Chain) -> None:
    report = chain.run / "report"
    html = (report / "index.html").read_text()
    for pbr in chain.truth["pbrs"]:
        t = _target_of(chain, pbr)
        assert f"../reconstructions/{t['id']}/compact.laz" in html
        assert (chain.run / "reconstructions" / str(t["id"]) / "compact.laz").stat().st_size > 1000
    csv_lines = (report / "pbrs.csv").read_text().strip().splitlines()
    assert len(csv_lines) == 1 + len(chain.truth["pbrs"])
    geo = json.loads((report / "pbrs.geojson").read_text())
    lon, lat = geo["features"][0]["geometry"]["coordinates"][:2]
    g = chain.truth["gps_origin"]
    assert abs(lat - g["latitude"]) < 1e-3 and abs(lon - g["longitude"]) < 1e-3
