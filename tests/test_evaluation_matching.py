from __future__ import annotations

import numpy as np
import pytest

from pbrcli.evaluation.matching import TargetRecord, box_iou, detection_counts, score_stages

TRUTH = np.array([[0.0, 0.0, 1.0], [10.0, 0.0, 1.0], [0.0, 10.0, 1.0]])


def rec(i: int, xy: tuple[float, float], *states: str) -> TargetRecord:
    return TargetRecord(i, np.array([xy[0], xy[1], 1.0]), ("tracking", *states))


def by_stage(scores):
    return {s.stage: s for s in scores}


def test_false_positive_missed_pbr_and_duplicate() -> None:
    targets = [
        rec(1, (0.2, 0.1), "converging", "converged", "mapped"),
        rec(2, (10.3, -0.2), "converging", "converged"),
        rec(3, (0.1, -0.3), "converging"),  # duplicate of PBR 0
        rec(4, (30.0, 30.0)),  # false positive, far from every rock
    ]
    s = by_stage(score_stages(targets, TRUTH))
    g = s["generation"]
    # The duplicate lies on a rock: correct for the paper's precision, not one-to-one.
    assert (g.targets, g.true_positives, g.false_positives, g.missed) == (4, 3, 1, 1)
    assert g.precision == pytest.approx(0.75) and g.precision_one_to_one == pytest.approx(0.5)
    assert g.recall == pytest.approx(2 / 3)
    assert g.false_positive_ids == (4,) and g.duplicates == (3,) and g.missed_pbrs == (2,)
    c = s["converging"]
    assert (c.targets, c.true_positives, c.duplicates) == (3, 3, (3,))
    assert s["converged"].precision == 1.0 and s["converged"].recall == pytest.approx(2 / 3)
    m = s["mapped"]
    assert m.matches == ((1, 0),) and m.recall == pytest.approx(1 / 3)


def test_no_targets_gives_zero_recall_and_undefined_precision() -> None:
    s = by_stage(score_stages([], TRUTH))
    assert s["generation"].precision is None and s["generation"].recall == 0.0
    assert s["mapped"].missed == 3


def test_distance_threshold() -> None:
    s = by_stage(score_stages([rec(1, (1.6, 0.0))], TRUTH, max_distance=1.5))
    assert s["generation"].true_positives == 0
    s = by_stage(score_stages([rec(1, (1.4, 0.0))], TRUTH, max_distance=1.5))
    assert s["generation"].true_positives == 1


def test_box_iou_and_detection_counts() -> None:
    a = np.array([[0, 0, 10, 10]], dtype=float)
    b = np.array([[5, 0, 15, 10], [100, 100, 110, 110]], dtype=float)
    assert box_iou(a, b)[0, 0] == pytest.approx(50 / 150)
    assert box_iou(a, b)[0, 1] == 0.0
    assert detection_counts(np.array([[0, 0, 10, 10], [50, 50, 60, 60]]), np.array([[1, 0, 10, 10]])) == (1, 1, 0)
    assert detection_counts(np.zeros((0, 4)), a) == (0, 0, 1)
