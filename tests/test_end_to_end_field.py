"""End to end on the seven-PBR field: every PBR's alpha within 3 degrees of the truth (issue 7).

The survey is the shipped ``blender_field`` scenario (seven PBRs on
pedestals over rolling terrain, the authors' Experiment II layout) at its
own seed (20210702) and at ``--seed 0`` (another world: the closed loop's
seed-0 layout and rocks), flown by the simulator's scripted flight with the
paper's worst-case detector (precision 88.7 %, recall 78.3 %); then
``replay``, ``reconstruct``, ``report`` and ``evaluate``, as ``pbrmap`` runs
them. About ten minutes a world on the shared 2-core machine (the seven
reconstructions are most of it).

Measured at the scenario's seed (docs/fragility.md, "The flank's inward lean
capped"): errors +1.3, +0.3, -0.3, -0.5, +0.5, -0.3 and -0.7 degrees for
PBRs 1 to 7 (before the inward cap: up to -2.07). At seed 0 (2026-12-13,
docs/reconstruction.md table C): +0.2, +0.4, +0.1, +0.2, +0.2, +0.5, +0.1;
before the pose refinement registered disagreeing pairs again PBR 7 was at
-3.8 (a doubled surface) and PBR 6 `partial contact`, and before the replay
deregistered the supervisor's duplicates the report listed PBR 1 twice.
The closed loop's figures are
``make evaluate``'s (docs/evaluation.md): the analysis gives every PBR it
analyses within 3 degrees there too, but not every PBR gets an alpha.
"""

from __future__ import annotations

import csv
import json
from typing import Any

import pytest

from pbrcli.config import Config

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module", params=[None, 0], ids=["scenario-seed", "seed-0"])
def evaluation(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    from click.testing import CliRunner

    from pbrcli.cli import cli
    from pbrcli.pipeline.source import replay_log
    from pbrcli.reconstruction.run import reconstruct_run
    from pbrcli.report.build import build_report
    from pbrcli.sim.scenario import load_scenario
    from pbrcli.sim.survey import simulate

    root = tmp_path_factory.mktemp("field")
    cfg = Config()
    # its detector: 88.7 % / 78.3 %; seed None: the scenario's own
    result = simulate(load_scenario("blender_field"), cfg, root / "survey.bag", seed=request.param)
    replay_log([result.log], root / "RUN", cfg, record=False)
    reconstruct_run(root / "RUN", cfg, n_jobs=2, progress=False)
    build_report(root / "RUN", cfg)
    res = CliRunner().invoke(cli, ["evaluate", str(root / "RUN"), "--truth", str(result.truth)])
    assert res.exit_code == 0, res.output
    out = dict(json.loads((root / "RUN" / "evaluation" / "evaluation.json").read_text()))
    with (root / "RUN" / "report" / "pbrs.csv").open() as f:
        out["report_rows"] = list(csv.DictReader(f))
    return out


def test_every_pbr_of_the_field_is_analysed_within_3_degrees(evaluation: dict[str, Any]) -> None:
    pbrs = evaluation["pbrs"]
    assert len(pbrs) == 7
    for p in pbrs:
        print(f"\nPBR {p['pbr_id']} (target {p['target_id']}, {p['best_stage']}): alpha {p['alpha_deg']} deg, "
              f"true {p['alpha_true_deg']:.2f}, error {p['alpha_error_deg']} ({p['report_status']})")
    for p in pbrs:
        assert p["report_status"] == "analysed", p
        assert abs(p["alpha_error_deg"]) < 3.0, p


def test_the_report_lists_each_rock_once(evaluation: dict[str, Any]) -> None:
    """No two rows of pbrs.csv within duplicate_radius of each other (the field's rocks are metres apart)."""
    import numpy as np

    xy = np.array([[float(r["x_m"]), float(r["y_m"])] for r in evaluation["report_rows"]])
    assert len(xy) >= 7
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2) + np.eye(len(xy)) * 1e9
    assert d.min() > Config().points.duplicate_radius, d.min()
