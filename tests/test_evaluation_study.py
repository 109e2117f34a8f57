from __future__ import annotations

from pbrcli.evaluation.study import summarise


def result(seed: int, gen_p: float, conv_r: float, mapped_r: float, fps: list[int], missed: list[int]) -> dict:
    def stage(p: float, r: float) -> dict:
        return {"precision": p, "recall": r, "precision_one_to_one": p, "false_positive_ids": fps,
                "missed_pbrs": missed}
    return {"seed": seed, "stages": {"generation": stage(gen_p, 1.0), "converging": stage(1.0, 1.0),
                                     "converged": stage(1.0, conv_r), "mapped": stage(1.0, mapped_r)}}


def test_mean_worst_and_the_seeds_that_miss_a_goal() -> None:
    text, data = summarise([
        result(0, 0.95, 1.0, 1.0, [], []),
        result(1, 0.80, 6 / 7, 6 / 7, [12], [4]),
        {"seed": 2, "failed_step": "simulate", "exit": 1, "log": "x/steps.log"},
    ])
    gen = data["table"]["generation.precision"]
    assert gen["mean"] == 0.875 and gen["worst"] == 0.80 and gen["worst_seed"] == 1
    missed = {(m["seed"], m["stage"], m["figure"]) for m in data["misses"]}
    assert missed == {(1, "generation", "precision"), (1, "converged", "recall"), (1, "mapped", "recall")}
    assert "seed 1: 80.0 % (false positives [12])" in text
    assert "seed 1: 85.7 % (missed PBRs [4])" in text
    assert "seed 2: `simulate` failed" in text
    assert "mapped precision >= 100 %: met on every seed" in text


def test_alpha_errors_over_the_seeds_and_the_pbrs_outside_three_degrees() -> None:
    a = result(0, 1.0, 1.0, 1.0, [], [])
    a["pbrs"] = [{"pbr_id": 1, "alpha_error_deg": 0.5}, {"pbr_id": 2, "alpha_error_deg": -3.5}]
    b = result(1, 1.0, 1.0, 1.0, [], [])
    b["pbrs"] = [{"pbr_id": 1, "alpha_error_deg": 1.0},
                 {"pbr_id": 2, "alpha_error_deg": None, "report_status": "no base"}]
    text, data = summarise([a, b])
    alpha = data["alpha"]
    assert (alpha["pbrs"], alpha["with_alpha"], alpha["within_goal"]) == (4, 3, 2)
    assert abs(alpha["mean_abs_error_deg"] - 5.0 / 3.0) < 1e-12
    assert alpha["worst"] == {"error_deg": 3.5, "seed": 0, "pbr": 2}
    assert "seed 0, PBR 2: -3.50 deg" in text and "seed 1, PBR 2: no alpha (no base)" in text
    assert "seed 0, PBR 1" not in text
