"""The detector model: IoU scoring and tuning to a requested precision and recall."""

from __future__ import annotations

import numpy as np
import pytest

from pbrcli.sim.detector import DetectorModel, iou, match_count, score_detections


def test_iou_of_known_boxes() -> None:
    a = np.array([[0, 0, 10, 10]], float)
    b = np.array([[5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 10, 10]], float)
    np.testing.assert_allclose(iou(a, b), [[50 / 150, 0.0, 1.0]])


def test_matching_is_one_to_one() -> None:
    truth = np.array([[0, 0, 10, 10]], float)
    two = np.array([[0, 0, 10, 10], [1, 0, 11, 10]], float)
    assert match_count(two, truth) == 1
    p, r, tp, n_det, n_true = score_detections([(two, truth), (np.zeros((0, 4)), truth)])
    assert (p, r, tp, n_det, n_true) == (0.5, 0.5, 1, 2, 2)
    assert match_count(np.array([[0, 0, 10, 19]], float), truth) == 1  # IoU 100/190 = 0.526 > 0.5
    assert match_count(np.array([[0, 0, 10, 21]], float), truth) == 0  # 100/210 < 0.5


def _stream(model: DetectorModel, n_frames: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    frames = []
    for i in range(n_frames):
        n = int(rng.integers(0, 3)) if i % 4 else 0
        x, y = rng.uniform(0, 500, n), rng.uniform(0, 350, n)
        w = rng.uniform(12, 120, n)
        truth = np.column_stack([x, y, x + w, y + 0.8 * w])
        distractors = [np.array([100.0, 100.0, 160.0, 150.0])] if i % 5 == 0 else []
        det = model.step(0.1 * i, list(truth), distractors, 640, 480)
        frames.append((det.boxes, truth))
    return frames


@pytest.mark.parametrize("precision, recall", [(0.887, 0.783), (0.95, 0.95), (0.6, 0.5), (1.0, 0.9)])
def test_measured_rates_land_on_the_targets(precision: float, recall: float) -> None:
    model = DetectorModel(precision, recall, np.random.default_rng(1))
    p, r, _, _, n_true = score_detections(_stream(model, 600, 2))
    assert n_true > 400
    assert abs(p - precision) < 0.03 and abs(r - recall) < 0.03


def test_decisions_are_random_but_reproducible() -> None:
    a = _stream(DetectorModel(0.887, 0.783, np.random.default_rng(5)), 50, 3)
    b = _stream(DetectorModel(0.887, 0.783, np.random.default_rng(5)), 50, 3)
    c = _stream(DetectorModel(0.887, 0.783, np.random.default_rng(6)), 50, 3)
    assert all(np.array_equal(x[0], y[0]) for x, y in zip(a, b, strict=True))
    assert not all(x[0].shape == y[0].shape and np.array_equal(x[0], y[0]) for x, y in zip(a, c, strict=True))


def test_boxes_stay_inside_the_image_and_are_noisy() -> None:
    model = DetectorModel(1.0, 1.0, np.random.default_rng(0), corner_noise=0.05)
    truth = np.array([600.0, 440.0, 640.0, 480.0])
    boxes = np.vstack([model.step(0.0, [truth], [], 640, 480).boxes for _ in range(50)])
    assert boxes[:, [0, 2]].max() <= 640 and boxes[:, [1, 3]].max() <= 480 and boxes.min() >= 0
    assert boxes[:, 0].std() > 0.5  # corners move
