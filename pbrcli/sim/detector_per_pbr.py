"""The detector model with one recall credit per PBR, so that each rock is missed evenly.

:class:`~pbrcli.sim.detector.DetectorModel` drives recall by error
diffusion with one credit shared by every true box of the flight. With one
PBR in view its misses are regular (a miss every fourth or fifth frame at a
recall of 78 %), but with two or more in view the shared credit aliases:
the misses pile onto one rock, which is then missed every second or third
frame for seconds while the other is never missed. SORT passes a track on
only after ``min_hits`` consecutive hits (its hit streak restarts at every
miss), so the starved rock reaches the 3D points tracker not at all, and
the tracker deregisters it after ``T_pts_missing`` iterations. Measured on
a synthetic stream at 10 Hz, SORT ``min_hits = 3`` and
``T_pts_missing = 10``: about 10 such losses per rock per 100 s with two or
three rocks in view, none with one (tests/test_closed_loop.py). In the
closed loop that dropped nearly every target during its estimation circle.

:class:`PerPbrDetectorModel` gives every PBR (by its id) its own credit: a
visible PBR adds ``r`` to its credit and is found when the credit exceeds a
uniform random number, the credit dropping by one when the found box kept
IoU > 0.5 under its corner noise. ``r = R`` then holds per rock, whatever
else is in view. Box noise and false positives (precision) are the base
model's: it is handed the found boxes with recall 1.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from pbrcli.data import Detections
from pbrcli.sim.detector import IOU_MATCH, DetectorModel, iou

FloatArray = NDArray[np.float64]


class PerPbrDetectorModel(DetectorModel):
    """Detector model with per-PBR error diffusion of its recall (module docstring).

    Parameters
    ----------
    precision, recall : target precision and recall (fractions, per box at IoU > 0.5).
    rng : the only source of randomness.
    corner_noise, clutter_fraction : as :class:`~pbrcli.sim.detector.DetectorModel`.
    """

    def __init__(self, precision: float, recall: float, rng: np.random.Generator, corner_noise: float = 0.03,
                 clutter_fraction: float = 0.5) -> None:
        if not 0.0 <= recall <= 1.0:
            raise ValueError("recall must be in [0, 1]")
        super().__init__(precision, 1.0, rng, corner_noise, clutter_fraction)
        self.target_recall = recall  # the base model (recall 1) reports every box it is handed
        self._credit: dict[int, float] = {}

    def step_ids(self, t: float, truth: Sequence[FloatArray], truth_ids: Sequence[int],
                 distractors: Sequence[FloatArray], width: int, height: int, frame_id: str = "") -> Detections:
        """Boxes reported on the image at stamp ``t`` (s); ``truth_ids`` name the PBR of each true box (px)."""
        if len(truth_ids) != len(truth):
            raise ValueError(f"{len(truth)} true boxes but {len(truth_ids)} ids")
        found: list[tuple[int, FloatArray]] = []
        for box, pid in zip(truth, truth_ids, strict=True):
            c = self._credit.get(int(pid), 0.0) + self.target_recall
            self._credit[int(pid)] = c
            if c >= self._rng.uniform():
                found.append((int(pid), np.asarray(box, dtype=float)))
        det = super().step(t, [b for _, b in found], distractors, width, height, frame_id)
        # the base model puts the boxes it was handed first, in order, before its false positives
        for k, (pid, box) in enumerate(found):
            if iou(det.boxes[k], box)[0, 0] > IOU_MATCH:
                self._credit[pid] -= 1.0
        return det
