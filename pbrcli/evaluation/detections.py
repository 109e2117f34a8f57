"""Per-frame detection precision and recall against the simulator's true boxes.

For each detection message of the log whose stamp has a true frame (the
simulator writes the true box of every visible PBR at each detection stamp),
the logged boxes are paired one-to-one with the true ones; a pair counts
when IoU > 0.5. Over the survey:

    precision = true positives / logged boxes,  recall = true positives / true boxes

The paper reports its *worst* detection figures; a single frame is too small
a sample for that (one box), so the worst is taken over consecutive windows
of ``window_s`` seconds of log time holding at least ``min_boxes`` true
boxes: the lowest window precision and the lowest window recall.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbrcli.evaluation.matching import detection_counts
from pbrcli.evaluation.truth import TruthError

FloatArray = NDArray[np.float64]


def load_true_frames(path: Path) -> dict[float, FloatArray]:
    """The simulator's per-detection-stamp true boxes: {stamp rounded to 1 us: (M, 4)}."""
    try:
        with np.load(path, allow_pickle=False) as data:
            t, offsets, boxes = data["t"], data["offsets"], data["boxes"]
    except (OSError, KeyError, ValueError) as exc:
        raise TruthError(f"not a readable true-boxes file ({exc})", path) from None
    return {round(float(ti), 6): boxes[offsets[i]:offsets[i + 1]] for i, ti in enumerate(t)}


def score_frames(frames: Iterable[tuple[float, FloatArray]], truth: dict[float, FloatArray],
                 window_s: float = 20.0, min_boxes: int = 10) -> dict[str, Any]:
    """Overall and worst-window precision / recall of logged ``(stamp, boxes (N, 4))`` frames."""
    rows = []
    for t, boxes in frames:
        true = truth.get(round(float(t), 6))
        if true is None:
            continue
        tp, fp, fn = detection_counts(boxes, true)
        rows.append((float(t), tp, fp, fn))
    if not rows:
        return {"available": False, "reason": "no logged detection stamp has a true frame"}
    arr = np.array(rows)
    tp, fp, fn = arr[:, 1].sum(), arr[:, 2].sum(), arr[:, 3].sum()
    window = np.floor((arr[:, 0] - arr[0, 0]) / window_s).astype(int)
    worst_p, worst_r = 1.0, 1.0
    n_windows = 0
    for w in np.unique(window):
        sel = arr[window == w]
        wtp, wfp, wfn = sel[:, 1].sum(), sel[:, 2].sum(), sel[:, 3].sum()
        if wtp + wfn < min_boxes:
            continue
        n_windows += 1
        worst_r = min(worst_r, wtp / (wtp + wfn))
        if wtp + wfp:
            worst_p = min(worst_p, wtp / (wtp + wfp))
    return {
        "available": True,
        "frames": len(rows),
        "iou_threshold": 0.5,
        "precision": float(tp / (tp + fp)) if tp + fp else None,
        "recall": float(tp / (tp + fn)) if tp + fn else None,
        "worst_precision": float(worst_p) if n_windows else None,
        "worst_recall": float(worst_r) if n_windows else None,
        "window_s": window_s,
        "windows": n_windows,
        "true_positives": int(tp), "false_positives": int(fp), "missed": int(fn),
    }


def logged_frames(log_paths: list[Path], topic: str) -> Iterable[tuple[float, FloatArray]]:
    """(image stamp, boxes) of every readable detection message on ``topic`` of the log."""
    from pbrcli.errors import BadMessage
    from pbrcli.io.logs import open_log
    from pbrcli.io.messages import to_detections

    with open_log(log_paths) as log:
        for msg in log.messages([topic]):
            try:
                det = to_detections(msg.decode(), msg.msgtype)
            except BadMessage:
                continue
            yield det.t, det.boxes
