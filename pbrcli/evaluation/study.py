"""The multi-seed study behind ``make evaluate``: Table I over several simulated surveys.

For each seed: ``pbrmap simulate SCENARIO --seed S`` (closed loop by default,
the paper's worst-case detector), ``pbrmap replay``, ``pbrmap reconstruct``,
``pbrmap report`` (for the alpha error) and ``pbrmap evaluate``; then the mean and the worst of every figure over the
seeds, checked against the project's goals:

- mapped precision and recall 100 % on every seed;
- converged recall at least 95 % (the paper: 87.5 %);
- generation precision at least 90 % (the paper: 84.6 %).

Where a goal is missed the output names the seed and the targets (false
positives, missed PBRs) so that the cause can be found in that seed's RUN.
Each step runs as the command a user would run, so the study also checks the
commands end to end.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pbrcli.io.atomic import write_json, write_text

GOALS: tuple[tuple[str, str, float], ...] = (
    ("mapped", "precision", 1.0),
    ("mapped", "recall", 1.0),
    ("converged", "recall", 0.95),
    ("generation", "precision", 0.90),
)
STAGES = ("generation", "converging", "converged", "mapped")


def _run(args: Sequence[str], log: Path) -> int:
    with open(log, "a", encoding="utf-8") as fh:
        fh.write("$ " + " ".join(args) + "\n")
        fh.flush()
        return subprocess.run(args, stdout=fh, stderr=subprocess.STDOUT, check=False).returncode


def run_seed(scenario: str, seed: int, out: Path, closed_loop: bool, precision: float, recall: float,
             jobs: int | None) -> dict[str, Any]:
    """Simulate, replay, reconstruct and evaluate one seed; the evaluation dict (or the failing step)."""
    pbrmap = [sys.executable, "-m", "pbrcli"]
    folder = out / f"seed-{seed}"
    folder.mkdir(parents=True, exist_ok=True)
    log, truth, run = folder / "survey.bag", folder / "survey.truth.json", folder / "RUN"
    steps_log = folder / "steps.log"
    sim = [*pbrmap, "simulate", scenario, "-o", str(log), "--truth", str(truth), "--seed", str(seed),
           "--precision", str(precision), "--recall", str(recall), "--quiet"]
    if closed_loop:
        sim.append("--closed-loop")
    steps = [
        ("simulate", sim),
        ("replay", [*pbrmap, "replay", str(log), "-o", str(run), "--quiet"]),
        ("reconstruct", [*pbrmap, "reconstruct", str(run), "--quiet", *(["-j", str(jobs)] if jobs else [])]),
        ("report", [*pbrmap, "report", str(run), "--quiet"]),
        ("evaluate", [*pbrmap, "evaluate", str(run), "--truth", str(truth)]),
    ]
    timings = {}
    for name, args in steps:
        if name == "simulate" and log.exists() and truth.exists():
            timings[name] = 0.0  # reuse a finished survey of this seed
            continue
        t0 = time.perf_counter()
        code = _run(args, steps_log)
        timings[name] = round(time.perf_counter() - t0, 1)
        # reconstruct exits 1 when a target fails, and a failed report only loses the alpha
        # column: the evaluation still says what was mapped.
        if code != 0 and name not in ("reconstruct", "report"):
            return {"seed": seed, "failed_step": name, "exit": code, "log": str(steps_log), "seconds": timings}
    result: dict[str, Any] = json.loads((run / "evaluation" / "evaluation.json").read_text(encoding="utf-8"))
    result["seed"] = seed
    result["seconds"] = timings
    return result


def summarise(results: list[dict[str, Any]]) -> tuple[str, dict[str, Any]]:
    """Markdown summary (mean and worst per figure, goals with the seeds that miss them) and its data."""
    done = [r for r in results if "stages" in r]
    lines = [f"# Multi-seed study: {len(done)} of {len(results)} seeds evaluated", ""]
    for r in results:
        if "failed_step" in r:
            lines.append(f"- seed {r['seed']}: `{r['failed_step']}` failed (exit {r['exit']}), see {r['log']}")
    lines += ["", "| stage | figure | mean | worst | worst seed |", "| --- | --- | --- | --- | --- |"]
    table: dict[str, Any] = {}
    for stage in STAGES:
        for fig in ("precision", "recall", "precision_one_to_one"):
            vals = [(r["stages"][stage][fig], r["seed"]) for r in done if r["stages"][stage][fig] is not None]
            if not vals:
                continue
            mean = sum(v for v, _ in vals) / len(vals)
            worst, seed = min(vals)
            table[f"{stage}.{fig}"] = {"mean": mean, "worst": worst, "worst_seed": seed, "n": len(vals)}
            lines.append(f"| {stage} | {fig} | {100 * mean:.1f} % | {100 * worst:.1f} % | {seed} |")
    lines += ["", "## Goals", ""]
    misses = []
    for stage, fig, goal in GOALS:
        bad = [r for r in done if (r["stages"][stage][fig] or 0.0) < goal - 1e-9]
        status = "met on every seed" if done and not bad else "MISSED"
        lines.append(f"- {stage} {fig} >= {100 * goal:.0f} %: {status}")
        for r in bad:
            s = r["stages"][stage]
            what = (f"false positives {s['false_positive_ids']}" if fig.startswith("precision")
                    else f"missed PBRs {s['missed_pbrs']}")
            lines.append(f"  - seed {r['seed']}: {100 * (s[fig] or 0):.1f} % ({what})")
            misses.append({"seed": r["seed"], "stage": stage, "figure": fig, "value": s[fig]})
    alpha_lines, alpha = _alpha_summary(done)
    lines += alpha_lines
    return "\n".join(lines) + "\n", {"table": table, "misses": misses, "alpha": alpha,
                                      "seeds": [r["seed"] for r in results]}


ALPHA_GOAL_DEG = 3.0  # issue 7: alpha within 3 degrees of the truth for every PBR


def _alpha_summary(done: list[dict[str, Any]]) -> tuple[list[str], dict[str, Any]]:
    """The report's alpha against the truth over every seed's PBRs: how many within 3 deg, mean |error|, worst.

    A PBR without an alpha (not mapped, not reconstructed, or refused by the
    analysis, e.g. "no base") counts against the goal and is listed with its status.
    """
    rows = [(r["seed"], p) for r in done for p in r.get("pbrs", [])]
    errors = [(abs(p["alpha_error_deg"]), seed, p["pbr_id"]) for seed, p in rows
              if p.get("alpha_error_deg") is not None]
    within = sum(1 for e, _, _ in errors if e <= ALPHA_GOAL_DEG)
    lines = ["", "## Alpha against the truth", ""]
    data: dict[str, Any] = {"pbrs": len(rows), "with_alpha": len(errors), "within_goal": within,
                            "goal_deg": ALPHA_GOAL_DEG, "mean_abs_error_deg": None, "worst": None, "outside": []}
    if not rows:
        return lines + ["no PBR in any evaluated seed"], data
    lines.append(f"- {len(errors)} of {len(rows)} PBRs with an alpha; {within} of {len(rows)} within "
                 f"{ALPHA_GOAL_DEG:.0f} deg of the truth")
    if errors:
        mean = sum(e for e, _, _ in errors) / len(errors)
        worst = max(errors)
        data["mean_abs_error_deg"], data["worst"] = mean, {"error_deg": worst[0], "seed": worst[1], "pbr": worst[2]}
        lines.append(f"- mean |error| {mean:.2f} deg; worst {worst[0]:.2f} deg (seed {worst[1]}, PBR {worst[2]})")
    for seed, p in rows:
        err = p.get("alpha_error_deg")
        if err is not None and abs(err) <= ALPHA_GOAL_DEG:
            continue
        what = (f"{err:+.2f} deg" if err is not None
                else f"no alpha ({p.get('report_status') or p.get('best_stage') or 'not found'})")
        lines.append(f"  - seed {seed}, PBR {p['pbr_id']}: {what}")
        data["outside"].append({"seed": seed, "pbr": p["pbr_id"], "error_deg": err,
                                "status": p.get("report_status")})
    return lines, data


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Table I over several simulated surveys (make evaluate).")
    parser.add_argument("--scenario", default="blender_field")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("-o", "--output", type=Path, default=Path("evaluation-study"))
    parser.add_argument("--scripted", action="store_true", help="scripted flights instead of the closed loop")
    parser.add_argument("--precision", type=float, default=0.887)
    parser.add_argument("--recall", type=float, default=0.783)
    parser.add_argument("--jobs", type=int, default=None)
    args = parser.parse_args(argv)
    results = []
    for seed in args.seeds:
        print(f"seed {seed}: simulate, replay, reconstruct, evaluate ...", flush=True)
        results.append(run_seed(args.scenario, seed, args.output, not args.scripted, args.precision,
                                args.recall, args.jobs))
    text, data = summarise(results)
    write_text(args.output / "study.md", text)
    write_json(args.output / "study.json", {"results": results, **data})
    print(text)
    print(f"written: {args.output / 'study.md'}, {args.output / 'study.json'}")
    return 1 if data["misses"] or any("failed_step" in r for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
