"""A detector model: the boxes a YOLO-like PBR detector would report, at a chosen precision and recall.

Ground truth per frame is the box of the visible pixels of each PBR (rock
and pedestal) in a label image (:func:`visible_boxes`), kept when it has at
least ``min_pixels`` pixels. The model then

- detects each true box or misses it, so that the fraction detected tends
  to the target recall ``R``;
- moves each corner of a detected box by Gaussian noise of std
  ``corner_noise * box size + 0.5 px``;
- adds false positives, on visible distractor boulders (their own boxes,
  noised) or on clutter (random boxes away from every PBR), at
  ``(1 - P) / P`` of the true positives, so that precision tends to ``P``.

Precision and recall are per box at IoU > 0.5 (:func:`score_detections`),
the paper's measure. Both rates are driven by error diffusion with a random
threshold: each true box adds ``R`` to a credit and is detected when the
credit exceeds a uniform random number (the credit then drops by one). The
credit stays bounded, so the realised rates converge to the targets as
``1/n`` rather than ``1/sqrt(n)``: a short simulated flight lands within a
point or two of the request while single decisions stay random. A detected
box whose noise took its IoU to 0.5 or below counts (and is accounted) as a
false positive and a miss.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import NDArray

from pbrcli.data import Detections
from pbrcli.sim.render import DISTRACTOR_BASE

FloatArray = NDArray[np.float64]

IOU_MATCH = 0.5
LABEL = "pbr"


def boxes_from_hits(u: NDArray[np.int64], v: NDArray[np.int64], labels: NDArray[np.int32], stride: int,
                    min_pixels: int) -> tuple[dict[int, FloatArray], dict[int, FloatArray]]:
    """Boxes (xmin, ymin, xmax, ymax) px of the visible PBRs and distractors from labelled pixels.

    ``u``, ``v`` are column and row indices of pixels on a grid of one ray
    per ``stride`` pixels, ``labels`` what each saw (> 0 only). Boxes are in
    full-image pixels (edges of the covered pixel blocks) and need
    ``min_pixels`` full-image pixels (``stride^2`` per grid pixel).
    Returns ``({pbr index: box}, {distractor index: box})``.
    """
    pbrs: dict[int, FloatArray] = {}
    distractors: dict[int, FloatArray] = {}
    if len(labels) == 0:
        return pbrs, distractors
    order = np.argsort(labels, kind="stable")
    lab, uu, vv = labels[order], u[order], v[order]
    ids, start, counts = np.unique(lab, return_index=True, return_counts=True)
    for k, s0, n in zip(ids.tolist(), start.tolist(), counts.tolist(), strict=True):
        if n * stride * stride < min_pixels:
            continue
        cu, cv = uu[s0:s0 + n], vv[s0:s0 + n]
        box = np.array([cu.min(), cv.min(), cu.max() + 1, cv.max() + 1], dtype=float) * stride
        if k >= DISTRACTOR_BASE:
            distractors[k - DISTRACTOR_BASE] = box
        else:
            pbrs[k] = box
    return pbrs, distractors


def visible_boxes(labels: NDArray[np.int32], stride: int, min_pixels: int,
                  ) -> tuple[dict[int, FloatArray], dict[int, FloatArray]]:
    """:func:`boxes_from_hits` of a whole label image (H, W) cast one ray per ``stride`` pixels."""
    v, u = np.nonzero(labels > 0)
    return boxes_from_hits(u.astype(np.int64), v.astype(np.int64), labels[v, u], stride, min_pixels)


def iou(a: FloatArray, b: FloatArray) -> FloatArray:
    """Intersection over union of (N, 4) and (M, 4) boxes: (N, M)."""
    a = np.asarray(a, dtype=float).reshape(-1, 4)
    b = np.asarray(b, dtype=float).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(rb - lt, 0, None), axis=2)
    area_a = np.prod(np.clip(a[:, 2:] - a[:, :2], 0, None), axis=1)
    area_b = np.prod(np.clip(b[:, 2:] - b[:, :2], 0, None), axis=1)
    union = area_a[:, None] + area_b[None, :] - inter
    return np.asarray(np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0))


def match_count(detected: FloatArray, truth: FloatArray, threshold: float = IOU_MATCH) -> int:
    """True positives of one frame: greedy one-to-one matches by IoU, highest first, IoU > ``threshold``."""
    if len(detected) == 0 or len(truth) == 0:
        return 0
    m = iou(detected, truth)
    n = 0
    while True:
        i, j = np.unravel_index(int(np.argmax(m)), m.shape)
        if m[i, j] <= threshold:
            return n
        n += 1
        m[i, :] = -1.0
        m[:, j] = -1.0


def score_detections(frames: Iterable[tuple[FloatArray, FloatArray]]) -> tuple[float, float, int, int, int]:
    """Precision and recall over frames of (detected (N, 4), truth (M, 4)) boxes at IoU > 0.5.

    Returns ``(precision, recall, true positives, detections, truth boxes)``;
    precision (recall) is 1 when there is no detection (no truth box).
    """
    tp = n_det = n_true = 0
    for det, truth in frames:
        tp += match_count(det, truth)
        n_det += len(det)
        n_true += len(truth)
    return (tp / n_det if n_det else 1.0, tp / n_true if n_true else 1.0, tp, n_det, n_true)


class DetectorModel:
    """Simulated PBR detector with target ``precision`` and ``recall`` (fractions).

    ``corner_noise`` is the corner noise std as a fraction of the box size;
    ``clutter_fraction`` the share of false positives put on clutter rather
    than on a visible distractor. All randomness comes from ``rng``.
    """

    def __init__(self, precision: float, recall: float, rng: np.random.Generator,
                 corner_noise: float = 0.03, clutter_fraction: float = 0.5) -> None:
        if not 0.0 < precision <= 1.0 or not 0.0 <= recall <= 1.0:
            raise ValueError("precision must be in (0, 1] and recall in [0, 1]")
        self.precision, self.recall = precision, recall
        self.corner_noise, self.clutter_fraction = corner_noise, clutter_fraction
        self._rng = rng
        self._recall_credit = 0.0
        self._fp_credit = 0.0

    def _noisy(self, box: FloatArray, width: int, height: int) -> FloatArray:
        size = np.array([box[2] - box[0], box[3] - box[1]] * 2)
        out = box + self._rng.normal(0.0, 1.0, 4) * (self.corner_noise * size + 0.5)
        out = np.clip(out, 0.0, [width, height, width, height])
        if out[2] - out[0] < 2:
            out[2] = min(width, out[0] + 2)
        if out[3] - out[1] < 2:
            out[3] = min(height, out[1] + 2)
        return np.asarray(out)

    def _clutter(self, truth: FloatArray, width: int, height: int) -> FloatArray | None:
        for _ in range(10):
            w = width * self._rng.uniform(0.05, 0.2)
            h = w * self._rng.uniform(0.6, 1.6)
            x0 = self._rng.uniform(0, max(1.0, width - w))
            y0 = self._rng.uniform(0, max(1.0, height - h))
            box = np.array([x0, y0, min(width, x0 + w), min(height, y0 + h)])
            if len(truth) == 0 or iou(box, truth).max() < 0.3:
                return box
        return None

    def step(self, t: float, truth: Sequence[FloatArray], distractors: Sequence[FloatArray],
             width: int, height: int, frame_id: str = "") -> Detections:
        """Boxes reported on the image at stamp ``t`` (s) given its true PBR and distractor boxes (px)."""
        truth_arr = np.asarray(truth, dtype=float).reshape(-1, 4)
        boxes: list[FloatArray] = []
        scores: list[float] = []
        n_tp = 0
        for box in truth_arr:
            self._recall_credit += self.recall
            if self._recall_credit < self._rng.uniform():
                continue
            noisy = self._noisy(box, width, height)
            boxes.append(noisy)
            scores.append(float(self._rng.uniform(0.5, 0.99)))
            if iou(noisy, box)[0, 0] > IOU_MATCH:
                self._recall_credit -= 1.0
                n_tp += 1
            else:
                self._fp_credit -= 1.0  # it is a false positive already
        self._fp_credit += n_tp * (1.0 - self.precision) / self.precision
        # Release false positives over the next frames too, not only beside true ones.
        for _ in range(3):
            if self._fp_credit < self._rng.uniform() or (not distractors and self._rng.uniform() < 0.5):
                break
            if distractors and self._rng.uniform() >= self.clutter_fraction:
                d = distractors[int(self._rng.integers(len(distractors)))]
                fp: FloatArray | None = self._noisy(np.asarray(d, dtype=float), width, height)
                if fp is not None and len(truth_arr) and iou(fp, truth_arr).max() > 0.3:
                    fp = None  # a distractor box on top of a PBR would be matched
            else:
                fp = self._clutter(truth_arr, width, height)
            if fp is None:
                break
            boxes.append(fp)
            scores.append(float(self._rng.uniform(0.3, 0.8)))
            self._fp_credit -= 1.0
        arr = np.asarray(boxes, dtype=float).reshape(-1, 4)
        return Detections(t=t, boxes=arr, scores=np.asarray(scores, dtype=float),
                          labels=tuple(LABEL for _ in boxes), frame_id=frame_id)
