"""SORT bounding-box tracking (Bewley et al., 2016), as the PBR mapping method uses it.

Every track is a constant-velocity Kalman filter on its box's centre, area and
aspect ratio (:mod:`pbrcli.perception.kalman`). Each frame, all tracks are
predicted, detections are associated with the predicted boxes by IoU, matched
tracks are updated, and every unmatched detection starts a new track. A track
is *registered* (given an identity the pipeline passes on) once its hit streak,
the number of consecutive frames it was matched after the one it was born in,
reaches ``min_hits`` (T_bbox_hit); it is dropped once it has gone more than
``max_age`` frames (T_bbox_missing) without a match.

All tracks are the columns of one field-major table (the Kalman state and
covariance rows of :mod:`~pbrcli.perception.kalman`, then id, frames since the
last match, hit streak and matched detection), so a frame costs a fixed few
dozen numpy operations whatever the number of tracks. The Hungarian solver runs only when
the thresholded IoU matrix is not already one-to-one.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from pbrcli.perception import kalman

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

# Bookkeeping rows below the Kalman rows of the track table (floats: exact for
# integers up to 2**53): id, frames since the last match, hit streak, and the
# index of the detection matched in the current frame (-1 if none).
_ID, _SINCE_UPDATE, _HIT_STREAK, _DET = range(kalman.N_ROWS, kalman.N_ROWS + 4)
_N_ROWS = kalman.N_ROWS + 4


def frames_from_seconds(seconds: float, rate_hz: float) -> int:
    """A duration as a whole number of detector frames, at least 1.

    ``max(1, round(seconds * rate_hz))``: T_bbox_hit and T_bbox_missing are
    configured in seconds (the authors' 50 frames at ~30 Hz) so that they mean
    the same on a log whose detector ran at another rate.

    Parameters
    ----------
    seconds : float
        Duration in seconds (>= 0).
    rate_hz : float
        Detection rate in frames per second (> 0).
    """
    if not rate_hz > 0.0 or not np.isfinite(rate_hz):
        raise ValueError(f"detection rate must be positive and finite, got {rate_hz}")
    if seconds < 0.0 or not np.isfinite(seconds):
        raise ValueError(f"duration must be non-negative and finite, got {seconds}")
    return max(1, int(round(seconds * rate_hz)))


@dataclass(frozen=True)
class TrackedBoxes:
    """The tracks matched or born in one frame, newest first (decreasing id).

    Every detection of the frame appears exactly once: it either updated a
    track or started one. Attributes are parallel arrays of length K.

    Attributes
    ----------
    ids : (K,) int64
        Track identities, 1-based, increasing in order of creation.
    boxes : (K, 4) float64
        The Kalman state after the update, as ``xmin, ymin, xmax, ymax`` px
        (for a track born this frame, its detection as the filter holds it).
    detection_index : (K,) int64
        Index into the frame's input detections that each track was matched to.
    scores : (K,) float64
        That detection's score (NaN when no scores were given).
    registered : (K,) bool
        True for tracks whose hit streak reached ``min_hits`` (or, with
        ``report_startup_frames``, every track during the first ``min_hits``
        frames, as the original SORT writes them).
    """

    ids: IntArray
    boxes: FloatArray
    detection_index: IntArray
    scores: FloatArray
    registered: BoolArray

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    def registered_only(self) -> TrackedBoxes:
        """The registered subset: what SORT reports and the pipeline passes on."""
        m = self.registered
        return TrackedBoxes(self.ids[m], self.boxes[m], self.detection_index[m], self.scores[m], m[m])


def iou_matrix(a: FloatArray, b: FloatArray) -> FloatArray:
    """Intersection over union of every pair of corner boxes.

    ``IoU(a_i, b_j) = |a_i ∩ b_j| / (|a_i| + |b_j| - |a_i ∩ b_j|)`` with areas
    in px^2; disjoint boxes give 0.

    Parameters
    ----------
    a : (N, 4) float64
    b : (M, 4) float64
        Boxes ``xmin, ymin, xmax, ymax``.

    Returns
    -------
    (N, M) float64
    """
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return _iou(a, b, area_a, area_b)


def _iou(a: FloatArray, b: FloatArray, area_a: FloatArray, area_b: FloatArray) -> FloatArray:
    """:func:`iou_matrix` with the areas given (the tracker has them already)."""
    a3 = a[:, None, :]
    b3 = b[None, :, :]
    wh = np.minimum(a3[..., 2:4], b3[..., 2:4])
    wh -= np.maximum(a3[..., 0:2], b3[..., 0:2])
    np.maximum(wh, 0.0, out=wh)
    inter = wh[..., 0] * wh[..., 1]
    union = area_a[:, None] + area_b
    union -= inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return inter / union


def associate(iou: FloatArray, threshold: float) -> tuple[IntArray, IntArray]:
    """Match detections (rows) to tracks (columns) by IoU.

    If the matrix thresholded at ``IoU > threshold`` has at most one entry in
    every row and column, those entries are the matches. Otherwise the
    assignment maximising total IoU is solved (Hungarian,
    ``scipy.optimize.linear_sum_assignment``) and pairs with
    ``IoU < threshold`` are dropped. This is SORT's rule; the shortcut only
    skips the solver where the solver could not change the answer.

    Parameters
    ----------
    iou : (N, M) float64
    threshold : float

    Returns
    -------
    det_idx, trk_idx : (K,) int64
        Matched pairs, sorted by detection index.
    """
    above = iou > threshold
    if above.sum(axis=1).max() <= 1 and above.sum(axis=0).max() <= 1:
        # One-to-one already; but if nothing is above, SORT still solves and
        # keeps pairs exactly at the threshold, so only skip when none exist.
        if above.any() or not (iou >= threshold).any():
            d, t = np.nonzero(above)
            return d, t
    # A zero-area pair gives 0/0; the solver refuses NaN, and such a pair is no match.
    cost = np.nan_to_num(iou, nan=0.0) if np.isnan(iou).any() else iou
    d, t = linear_sum_assignment(cost, maximize=True)
    keep = iou[d, t] >= threshold
    return d[keep], t[keep]


class SortTracker:
    """SORT multi-object tracker over corner boxes, one :meth:`step` per frame.

    Parameters
    ----------
    max_age : int
        T_bbox_missing in frames: a track is deleted once more than this many
        frames have passed since its last match.
    min_hits : int
        T_bbox_hit in frames: a track is registered once it has been matched
        in this many consecutive frames after its birth.
    iou_threshold : float
        Minimum IoU of a detection-track match.
    report_startup_frames : bool
        Reproduce the original SORT's quirk of registering every matched or
        new track while the frame count is at most ``min_hits`` (needed to
        match its MOT outputs; off for the pipeline).
    first_id : int
        Id given to the first track (ids are 1-based; pass another tracker's
        :attr:`next_id` to carry the counter over, as the original does
        between sequences).
    """

    def __init__(
        self,
        max_age: int,
        min_hits: int,
        iou_threshold: float,
        report_startup_frames: bool = False,
        first_id: int = 1,
    ) -> None:
        if max_age < 0 or min_hits < 0:
            raise ValueError("max_age and min_hits must be non-negative")
        if not 0.0 <= iou_threshold <= 1.0:
            raise ValueError(f"iou_threshold must be in [0, 1], got {iou_threshold}")
        self.max_age = int(max_age)
        self.min_hits = int(min_hits)
        self.iou_threshold = float(iou_threshold)
        self.report_startup_frames = bool(report_startup_frames)
        self.frame_count = 0
        self.next_id = int(first_id)
        # Field-major: column j is track j; columns stay in creation order.
        self._table = np.empty((_N_ROWS, 0))

    @property
    def n_tracks(self) -> int:
        """Number of live tracks (registered or not, matched or coasting)."""
        return int(self._table.shape[1])

    def step(self, boxes: FloatArray, scores: FloatArray | None = None) -> TrackedBoxes:
        """Advance one frame with this frame's detections.

        Parameters
        ----------
        boxes : (N, 4) float64
            Detections ``xmin, ymin, xmax, ymax`` in pixels (N may be 0).
            They should be finite with ``xmax > xmin`` and ``ymax > ymin``;
            the caller screens them (the pipeline counts bad boxes). Others
            never raise but give meaningless tracks (a NaN one is removed at
            the next predict).
        scores : (N,) float64, optional
            Detection scores; carried to the output, not used to associate.

        Returns
        -------
        TrackedBoxes
            One entry per detection, newest track first.
        """
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        n_det = boxes.shape[0]
        if scores is not None:
            scores = np.asarray(scores, dtype=np.float64).reshape(-1)
            if scores.shape[0] != n_det:
                raise ValueError(f"{n_det} boxes but {scores.shape[0]} scores")
        self.frame_count += 1
        with np.errstate(invalid="ignore", divide="ignore"):
            return self._step(boxes, scores)

    def _step(self, boxes: FloatArray, scores: FloatArray | None) -> TrackedBoxes:
        n_det = boxes.shape[0]
        table = self._table
        kalman.predict(table)
        since = table[_SINCE_UPDATE]
        table[_HIT_STREAK, since > 0.0] = 0.0
        since += 1.0
        table[_DET] = -1.0
        predicted = kalman.states_to_boxes(table)
        # One reduction says whether any track went NaN (negative area times ratio).
        if np.isnan(predicted.sum()):
            keep = ~np.isnan(predicted).any(axis=0)
            table, predicted = table[:, keep], predicted[:, keep]

        z = kalman.boxes_to_measurements(boxes)
        d: IntArray = np.empty(0, dtype=np.int64)
        if n_det and table.shape[1]:
            # Track areas from the state (s = w h up to rounding) save the corner arithmetic.
            iou = _iou(boxes, predicted.T, z[2], table[kalman.AREA_ROW])
            d, t = associate(iou, self.iou_threshold)
            if t.size:
                matched = kalman.update(table[:, t], z[:, d])
                matched[_SINCE_UPDATE] = 0.0
                matched[_HIT_STREAK] += 1.0
                matched[_DET] = d
                table[:, t] = matched

        if d.size < n_det:
            if d.size:
                unmatched = np.ones(n_det, dtype=bool)
                unmatched[d] = False
                new_d = np.flatnonzero(unmatched)
                z = z[:, new_d]
            else:
                new_d = np.arange(n_det)
            born = kalman.initial_table(z, extra_rows=4)
            born[_ID] = np.arange(self.next_id, self.next_id + new_d.size)
            born[_DET] = new_d
            self.next_id += new_d.size
            table = np.concatenate((table, born), axis=1)

        # Columns are in creation order, so reversed is newest first.
        current = table[:, np.flatnonzero(table[_SINCE_UPDATE] == 0.0)[::-1]]
        registered = current[_HIT_STREAK] >= self.min_hits
        if self.report_startup_frames and self.frame_count <= self.min_hits:
            registered[:] = True
        di = current[_DET].astype(np.int64)
        out = TrackedBoxes(
            ids=current[_ID].astype(np.int64),
            boxes=kalman.states_to_boxes(current).T,
            detection_index=di,
            scores=np.full(di.size, np.nan) if scores is None else scores[di],
            registered=registered,
        )

        alive = table[_SINCE_UPDATE] <= self.max_age
        if not alive.all():
            table = table[:, alive]
        self._table = table
        return out


def track_frames(
    frames: Iterable[tuple[int, FloatArray, FloatArray]], tracker: SortTracker
) -> Iterator[tuple[int, TrackedBoxes]]:
    """Run ``tracker`` over consecutive frames and yield each frame's registered tracks.

    Parameters
    ----------
    frames : iterable of (frame, boxes (N, 4), scores (N,))
        Every frame in order, empty ones included (e.g.
        :meth:`pbrcli.io.mot.MotDetections.by_frame`).
    tracker : SortTracker

    Yields
    ------
    (frame, TrackedBoxes)
        The registered tracks matched in that frame, newest first (possibly empty).
    """
    for frame, boxes, scores in frames:
        yield frame, tracker.step(boxes, scores).registered_only()
