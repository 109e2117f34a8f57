"""pbrmap evaluate's per-PBR errors: horizontal as the headline, vertical signed, alpha from the report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from test_evaluate import TARGETS, write_run, write_truth

from pbrcli.evaluation.evaluate import evaluate, table_markdown
from pbrcli.evaluation.truth import load_truth

FRAGILITY = [  # the report's rows: target 1 has an alpha, target 2 no base
    {"id": 1, "alpha_deg": 21.5, "status": "ok", "reason": None},
    {"id": 2, "alpha_deg": None, "status": "no base", "reason": "its base was not reconstructed"},
]


def test_vertical_error_is_signed_and_alpha_error_is_report_minus_truth(tmp_path: Path) -> None:
    truth = load_truth(write_truth(tmp_path))
    r = evaluate(TARGETS, truth, fragility=FRAGILITY)
    p1, p2, p3 = r["pbrs"]
    assert p1["vertical_error"] == pytest.approx(0.1)  # target z 1.1 over the true 1.0
    assert (p1["alpha_deg"], p1["alpha_true_deg"], p1["alpha_error_deg"]) == (21.5, 20.0, pytest.approx(1.5))
    assert p2["alpha_deg"] is None and p2["alpha_error_deg"] is None and p2["report_status"] == "no base"
    assert p3["target_id"] is None and p3["alpha_true_deg"] == 20.0 and p3["report_status"] is None
    md = table_markdown(r)
    assert "| 1 | 1 | mapped | 0.30 m | +0.10 m |" in md and "| 21.5 deg | 20.0 deg | +1.5 deg |" in md
    assert "none (no base)" in md


def test_without_a_report_alpha_is_not_evaluated(tmp_path: Path) -> None:
    r = evaluate(TARGETS, load_truth(write_truth(tmp_path)))
    assert all(p["alpha_deg"] is None and p["report_status"] is None for p in r["pbrs"])
    assert "no report" in table_markdown(r)


def test_cli_reads_the_runs_fragility_json(tmp_path: Path) -> None:
    from pbrcli.cli import cli

    truth = write_truth(tmp_path)
    run = write_run(tmp_path / "RUN", TARGETS)
    (run / "report").mkdir()
    (run / "report" / "fragility.json").write_text(json.dumps({"pbrs": FRAGILITY}))
    res = CliRunner().invoke(cli, ["evaluate", str(run), "--truth", str(truth)])
    assert res.exit_code == 0, res.output
    out = json.loads((run / "evaluation" / "evaluation.json").read_text())
    assert out["pbrs"][0]["alpha_error_deg"] == pytest.approx(1.5)
    assert "+1.5 deg" in res.output
