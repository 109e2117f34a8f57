"""Matching targets to true PBRs, and precision / recall per stage.

A target *lies on* a true PBR when the horizontal distance between the
target's centre and the PBR's centre of mass is at most ``max_distance``
(default 1.5 m: rocks in a field are metres apart, and a converging cloud's
centre sits within a few decimetres of its rock). For a stage S
(generation, converging, converged, mapped) the targets that *reached* S
(their state history holds S or a later state) are scored on their own, as
the paper's Table I does:

    precision(S) = targets of S lying on some true PBR / targets of S
    recall(S)    = true PBRs with a target of S on them / true PBRs

The paper's figures (e.g. generation 84.6 % = 11/13 for seven rocks) count a
second target on the same rock as correct, so this is the headline
precision. The stricter one-to-one precision is reported beside it: targets
are paired with PBRs by the Hungarian algorithm on distance, and a second
target on the same rock (a duplicate) counts as a false positive. With no
target at a stage, precision is undefined (None).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

FloatArray = NDArray[np.float64]

#: Stages of Table I, in order; each also counts the targets of every later stage.
STAGES: tuple[str, ...] = ("generation", "converging", "converged", "mapped")
_RANK = {"tracking": 0, "converging": 1, "converged": 2, "mapped": 3}


@dataclass(frozen=True)
class TargetRecord:
    """What evaluation needs of one target: id, centre (3,) m, and every state it was in."""

    id: int
    centre: FloatArray
    states: tuple[str, ...]

    def reached(self, stage: str) -> bool:
        """True when the target reached ``stage`` (generation: it existed)."""
        if stage == "generation":
            return True
        need = _RANK[stage]
        return any(_RANK.get(s, -1) >= need for s in self.states)


@dataclass(frozen=True)
class StageScore:
    """Counts and ratios of one stage (ratios in [0, 1], None where undefined)."""

    stage: str
    targets: int
    true_positives: int
    false_positives: int
    missed: int
    precision: float | None
    recall: float | None
    precision_one_to_one: float | None
    duplicates: tuple[int, ...]  # target ids lying on a PBR that another target of the stage took
    matches: tuple[tuple[int, int], ...]  # (target id, PBR index), one-to-one
    false_positive_ids: tuple[int, ...]
    missed_pbrs: tuple[int, ...]


def match(centres: FloatArray, truth: FloatArray, max_distance: float) -> list[tuple[int, int]]:
    """One-to-one matches (i, j) between centres (N, >=2) and truth (M, >=2) within ``max_distance`` (m, horizontal)."""
    if len(centres) == 0 or len(truth) == 0:
        return []
    d = np.linalg.norm(centres[:, None, :2] - truth[None, :, :2], axis=2)
    cost = np.where(d <= max_distance, d, 1e9)
    rows, cols = linear_sum_assignment(cost)
    return [(int(i), int(j)) for i, j in zip(rows, cols, strict=True) if d[i, j] <= max_distance]


def score_stages(targets: Sequence[TargetRecord], truth_centres: FloatArray,
                 max_distance: float = 1.5) -> list[StageScore]:
    """Precision and recall of the targets reaching each stage of :data:`STAGES`."""
    truth = np.asarray(truth_centres, dtype=float).reshape(-1, 3)
    out = []
    for stage in STAGES:
        reached = [t for t in targets if t.reached(stage)]
        centres = np.array([t.centre for t in reached], dtype=float).reshape(-1, 3)
        near: NDArray[np.bool_] = np.zeros((len(reached), len(truth)), dtype=bool)
        if len(reached) and len(truth):
            near = np.asarray(np.linalg.norm(centres[:, None, :2] - truth[None, :, :2], axis=2) <= max_distance)
        on_pbr: NDArray[np.bool_] = np.asarray(near.any(axis=1))
        pairs = match(centres, truth, max_distance)
        matched_t = {i for i, _ in pairs}
        found: NDArray[np.bool_] = np.asarray(near.any(axis=0))
        out.append(StageScore(
            stage=stage,
            targets=len(reached),
            true_positives=int(on_pbr.sum()),
            false_positives=int((~on_pbr).sum()),
            missed=int((~found).sum()),
            precision=float(on_pbr.mean()) if reached else None,
            recall=float(found.mean()) if len(truth) else None,
            precision_one_to_one=(len(pairs) / len(reached)) if reached else None,
            duplicates=tuple(t.id for k, t in enumerate(reached) if on_pbr[k] and k not in matched_t),
            matches=tuple((reached[i].id, j) for i, j in pairs),
            false_positive_ids=tuple(t.id for k, t in enumerate(reached) if not on_pbr[k]),
            missed_pbrs=tuple(int(j) for j in np.flatnonzero(~found)),
        ))
    return out


def box_iou(a: FloatArray, b: FloatArray) -> FloatArray:
    """IoU matrix (N, M) of boxes xmin, ymin, xmax, ymax (px)."""
    a = np.asarray(a, dtype=float).reshape(-1, 4)
    b = np.asarray(b, dtype=float).reshape(-1, 4)
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.asarray(np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0))


def detection_counts(predicted: FloatArray, true: FloatArray, iou: float = 0.5) -> tuple[int, int, int]:
    """(true positives, false positives, missed) of one frame's boxes, one-to-one at IoU > ``iou``."""
    p = np.asarray(predicted, dtype=float).reshape(-1, 4)
    t = np.asarray(true, dtype=float).reshape(-1, 4)
    if len(p) == 0 or len(t) == 0:
        return 0, len(p), len(t)
    m = box_iou(p, t)
    rows, cols = linear_sum_assignment(-m)
    tp = int(np.sum(m[rows, cols] > iou))
    return tp, len(p) - tp, len(t) - tp
