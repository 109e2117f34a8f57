"""``pbrmap evaluate``: score a RUN against ground truth, beside the paper's Table I.

The figures (all computed, none copied):

- per-frame detection precision and recall at IoU > 0.5, over the survey and
  the worst frame window, when the truth carries the true boxes of each
  detection frame;
- precision and recall of targets reaching generation, converging,
  converged and mapped (:mod:`pbrcli.evaluation.matching`);
- for each true PBR matched by a target: the horizontal error of the
  target's centre (m; the headline: a target's centre is the mean of its
  particles, which lie on the rock's visible surface and, before
  convergence, along the viewing rays, so it sits lower than the rock's
  centre of mass), the signed vertical error (m) and the 3-D error, and the
  share of the true rock's surface inside the target's b-cylinder;
- where the RUN has a report (``report/fragility.json``): the report's alpha
  beside the true one and their difference (deg), or the report's status
  and reason where it gives no alpha (e.g. "no base"). Reconstruction
  accuracy and completeness against the true mesh are measured by the tests
  (``tests/test_end_to_end.py``, :mod:`pbrcli.reconstruction.quality`), not here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.evaluation.matching import STAGES, StageScore, TargetRecord, score_stages
from pbrcli.evaluation.truth import Truth, TruthError

FloatArray = NDArray[np.float64]

#: The authors' Table I (Experiment II, seven synthetic PBRs): stage -> (precision, recall), in [0, 1].
PAPER_TABLE: dict[str, tuple[float, float]] = {
    "detection (worst)": (0.887, 0.783),
    "generation": (0.846, 1.0),
    "converging": (0.889, 1.0),
    "converged": (1.0, 0.875),
    "mapped": (1.0, 1.0),
}

#: Default matching distance between a target's centre and a true PBR (m, horizontal).
MATCH_DISTANCE = 1.5


@dataclass(frozen=True)
class PbrScore:
    """What evaluation found for one true PBR."""

    pbr_id: int
    target_id: int | None
    best_stage: str | None
    centre_error: float | None  # m, 3-D
    horizontal_error: float | None  # m
    inside_b_cylinder: float | None  # share of the true rock surface, [0, 1]
    vertical_error: float | None = None  # m, target centre z minus the true centre of mass z
    alpha_deg: float | None = None  # the report's minimum tipping angle
    alpha_true_deg: float | None = None
    alpha_error_deg: float | None = None  # report minus truth
    report_status: str | None = None  # the report's status for the target ("ok", "no base", ...)
    report_reason: str | None = None


def target_records(targets: Sequence[Mapping[str, Any]]) -> list[TargetRecord]:
    """The targets of a RUN's targets.json as :class:`TargetRecord` (targets without a centre are skipped)."""
    out = []
    for t in targets:
        centre = t.get("centre")
        if centre is None or not np.all(np.isfinite(np.asarray(centre, dtype=float))):
            continue
        states = tuple(str(s["state"]) for s in t.get("states", []) if "state" in s) or (str(t.get("state")),)
        out.append(TargetRecord(int(t["id"]), np.asarray(centre, dtype=float), states))
    return out


def _rock_surface_samples(mesh_file: Path | None, n: int = 4000) -> FloatArray | None:
    """Area-uniform samples of a true mesh's surface, seeded so evaluation is reproducible."""
    if mesh_file is None or not mesh_file.is_file():
        return None
    import open3d as o3d

    from pbrcli.reconstruction.quality import sample_surface

    mesh = o3d.io.read_triangle_mesh(mesh_file)
    if len(mesh.triangles) == 0:
        return None
    return sample_surface(np.asarray(mesh.vertices, dtype=float), np.asarray(mesh.triangles), n,
                          np.random.default_rng(0))


def share_inside_cylinder(points: FloatArray, cylinder: Mapping[str, Any]) -> float:
    """Share of ``points`` (N, 3) inside the vertical cylinder ``{centre, radius, z_min, z_max}``."""
    c = np.asarray(cylinder["centre"], dtype=float)[:2]
    r = np.linalg.norm(points[:, :2] - c, axis=1)
    inside = (r <= float(cylinder["radius"])) & (points[:, 2] >= float(cylinder["z_min"])) & (
        points[:, 2] <= float(cylinder["z_max"]))
    return float(np.mean(inside)) if len(points) else 0.0


def score_pbrs(targets: Sequence[Mapping[str, Any]], truth: Truth, stages: list[StageScore]) -> list[PbrScore]:
    """Per true PBR: the target that matched it at the highest stage, and its errors."""
    by_id = {int(t["id"]): t for t in targets}
    best: dict[int, tuple[str, int]] = {}
    for s in stages:  # later stages overwrite earlier ones
        for target_id, j in s.matches:
            best[j] = (s.stage, target_id)
    out = []
    for j, pbr in enumerate(truth.pbrs):
        if j not in best:
            out.append(PbrScore(pbr.id, None, None, None, None, None, alpha_true_deg=pbr.alpha_deg))
            continue
        stage, target_id = best[j]
        t = by_id[target_id]
        centre = np.asarray(t["centre"], dtype=float)
        inside = None
        if t.get("b_cylinder"):
            samples = _rock_surface_samples(pbr.rock_mesh_file or pbr.mesh_file)
            if samples is not None:
                inside = share_inside_cylinder(samples, t["b_cylinder"])
        out.append(PbrScore(
            pbr.id, target_id, stage,
            float(np.linalg.norm(centre - pbr.centre)),
            float(np.linalg.norm(centre[:2] - pbr.centre[:2])),
            inside, float(centre[2] - pbr.centre[2]), alpha_true_deg=pbr.alpha_deg))
    return out


def with_fragility(scores: Sequence[PbrScore], rows: Sequence[Mapping[str, Any]]) -> list[PbrScore]:
    """Add the report's alpha (``fragility.json`` rows, by target id) and its error against the truth (deg)."""
    import dataclasses

    by_id = {int(r["id"]): r for r in rows if "id" in r}
    out = []
    for s in scores:
        row = by_id.get(s.target_id) if s.target_id is not None else None
        if row is None:
            out.append(s)
            continue
        alpha = row.get("alpha_deg")
        alpha = None if alpha is None else float(alpha)
        err = None if alpha is None or s.alpha_true_deg is None else alpha - s.alpha_true_deg
        out.append(dataclasses.replace(s, alpha_deg=alpha, alpha_error_deg=err,
                                       report_status=row.get("status"), report_reason=row.get("reason")))
    return out


def check_truth_matches_run(truth: Truth, run_info: Mapping[str, Any]) -> None:
    """Refuse a truth file made for another log (different sha256 digest)."""
    run_digest = run_info.get("log", {}).get("sha256")
    if truth.log_sha256 and run_digest and truth.log_sha256 != run_digest:
        raise TruthError(
            f"belongs to another log: its digest {truth.log_sha256[:12]}... differs from the RUN's "
            f"log digest {run_digest[:12]}...", truth.path)


def evaluate(targets: Sequence[Mapping[str, Any]], truth: Truth, max_distance: float = MATCH_DISTANCE,
             detection: Mapping[str, Any] | None = None,
             fragility: Sequence[Mapping[str, Any]] | None = None) -> dict[str, Any]:
    """The whole evaluation as a JSON-ready dict (see the module docstring).

    ``fragility`` is the ``pbrs`` list of the RUN's ``report/fragility.json``, when there is one.
    """
    records = target_records(targets)
    stages = score_stages(records, truth.centres, max_distance)
    pbrs = score_pbrs(targets, truth, stages)
    if fragility is not None:
        pbrs = with_fragility(pbrs, fragility)
    result: dict[str, Any] = {
        "matching": {"rule": "a target lies on a true PBR when its centre is within max_distance_m "
                             "(horizontal) of the rock's centre of mass; precision counts targets lying on "
                             "a PBR (the paper's Table I), precision_one_to_one pairs targets and PBRs by "
                             "the Hungarian algorithm so that duplicates count as false positives",
                     "max_distance_m": max_distance},
        "true_pbrs": len(truth.pbrs),
        "targets": len(records),
        "reason": None if records else "the RUN has no targets",
        "stages": {s.stage: {
            "targets": s.targets, "true_positives": s.true_positives, "false_positives": s.false_positives,
            "missed": s.missed, "precision": s.precision, "recall": s.recall,
            "precision_one_to_one": s.precision_one_to_one, "duplicate_ids": list(s.duplicates),
            "false_positive_ids": list(s.false_positive_ids),
            "missed_pbrs": [truth.pbrs[j].id for j in s.missed_pbrs]} for s in stages},
        "pbrs": [p.__dict__ for p in pbrs],
        "detection": dict(detection) if detection else {"available": False,
                                                        "reason": "the truth file has no per-frame true boxes"},
        "paper": {k: {"precision": v[0], "recall": v[1]} for k, v in PAPER_TABLE.items()},
    }
    return result


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:.1f} %"


def table_markdown(result: Mapping[str, Any]) -> str:
    """Table I, pbrmap beside the paper, as Markdown."""
    lines = ["| stage | pbrmap precision | pbrmap recall | one-to-one precision | targets | paper precision "
             "| paper recall |", "| --- | --- | --- | --- | --- | --- | --- |"]
    det = result.get("detection", {})
    if det.get("available"):
        lines.append(f"| detection (all frames) | {_pct(det.get('precision'))} | {_pct(det.get('recall'))} "
                     f"| | {det.get('frames', '')} frames | | |")
        lines.append(f"| detection (worst {det.get('window_s', 0):g} s window) | {_pct(det.get('worst_precision'))} "
                     f"| {_pct(det.get('worst_recall'))} | | {det.get('windows', '')} windows | {_pct(PAPER_TABLE['detection (worst)'][0])} "
                     f"| {_pct(PAPER_TABLE['detection (worst)'][1])} |")
    for stage in STAGES:
        s = result["stages"][stage]
        paper = PAPER_TABLE[stage]
        lines.append(f"| {stage} | {_pct(s['precision'])} | {_pct(s['recall'])} | {_pct(s['precision_one_to_one'])} "
                     f"| {s['targets']} | {_pct(paper[0])} | {_pct(paper[1])} |")
    lines.append("")
    lines.append("| PBR | target | best stage | horizontal error | vertical error | inside b-cylinder "
                 "| alpha (report) | alpha (truth) | alpha error |")
    lines.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for p in result["pbrs"]:
        lines.append(f"| {p['pbr_id']} | {p['target_id'] or '-'} | {p['best_stage'] or 'missed'} "
                     f"| {_metres(p.get('horizontal_error'))} | {_metres(p.get('vertical_error'), signed=True)} "
                     f"| {_pct(p['inside_b_cylinder'])} | {_alpha_cell(p)} | {_deg(p.get('alpha_true_deg'))} "
                     f"| {_deg(p.get('alpha_error_deg'), signed=True)} |")
    lines.append("")
    lines.append("Horizontal error: the target's centre (the mean of its particles) to the rock's centre of "
                 "mass; the particles lie on the rock's visible surface, so the vertical error is mostly "
                 "negative and says little about the target's placement.")
    return "\n".join(lines) + "\n"


def _metres(x: float | None, signed: bool = False) -> str:
    return "n/a" if x is None else (f"{x:+.2f} m" if signed else f"{x:.2f} m")


def _deg(x: float | None, signed: bool = False) -> str:
    return "n/a" if x is None else (f"{x:+.1f} deg" if signed else f"{x:.1f} deg")


def _alpha_cell(p: Mapping[str, Any]) -> str:
    if p.get("alpha_deg") is not None:
        return _deg(p["alpha_deg"])
    status = p.get("report_status")
    return f"none ({status})" if status else "no report"
