"""The MOT-Challenge text format: detections in, tracks out.

A detection file (``det.txt``) has one box per line,
``frame, id, x, y, w, h, score, ...`` separated by commas or whitespace, where
``frame`` is 1-based, ``(x, y)`` is the top-left corner and ``(w, h)`` the size,
all in pixels; the id is -1 for detections and extra columns are ignored. A
track file has ``frame, id, x, y, w, h, 1, -1, -1, -1`` with coordinates written
``%.2f``, as the original SORT writes them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pbrcli.errors import PbrmapError
from pbrcli.io.atomic import atomic_open

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class MotDetections:
    """All detections of one MOT sequence, sorted by frame.

    Attributes
    ----------
    frames : (N,) int64
        1-based frame number of each box.
    boxes : (N, 4) float64
        ``xmin, ymin, xmax, ymax`` px (``x, y, x + w, y + h`` of the file).
    scores : (N,) float64
        Detection scores (1.0 where the file has no score column).
    """

    frames: IntArray
    boxes: FloatArray
    scores: FloatArray

    @property
    def last_frame(self) -> int:
        """Highest frame number (0 for an empty file)."""
        return int(self.frames[-1]) if self.frames.size else 0

    def by_frame(self) -> Iterator[tuple[int, FloatArray, FloatArray]]:
        """Yield ``(frame, boxes, scores)`` for every frame from 1 to :attr:`last_frame`.

        Frames without a detection are yielded with (0, 4) and (0,) arrays,
        because a tracker must still step through them.
        """
        bounds = np.searchsorted(self.frames, np.arange(1, self.last_frame + 2))
        for f in range(1, self.last_frame + 1):
            lo, hi = bounds[f - 1], bounds[f]
            yield f, self.boxes[lo:hi], self.scores[lo:hi]


def read_detections(path: str | Path) -> MotDetections:
    """Read a MOT-Challenge detection file.

    Blank lines and lines starting with ``#`` are skipped. A row with fewer
    than six columns, a non-integer or non-positive frame, a non-numeric or
    non-finite value, or a non-positive width or height raises
    :class:`~pbrcli.errors.PbrmapError` naming the file and the line number.
    Rows are stably sorted by frame.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise PbrmapError("no such detection file", path) from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise PbrmapError(f"cannot read detection file: {exc}", path) from exc
    frames: list[int] = []
    values: list[tuple[float, float, float, float, float]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split(",") if "," in line else line.split()
        if len(parts) < 6:
            raise PbrmapError(f"line {lineno}: expected at least 6 columns "
                              f"(frame,id,x,y,w,h[,score]), got {len(parts)}", path)
        try:
            frame_f = float(parts[0])
            x, y, w, h = (float(p) for p in parts[2:6])
            score = float(parts[6]) if len(parts) > 6 else 1.0
        except ValueError as exc:
            raise PbrmapError(f"line {lineno}: not a number ({exc})", path) from exc
        if not (frame_f.is_integer() and frame_f >= 1):
            raise PbrmapError(f"line {lineno}: frame must be an integer >= 1, got {parts[0].strip()}", path)
        if not all(math.isfinite(v) for v in (x, y, w, h, score)):
            raise PbrmapError(f"line {lineno}: non-finite value", path)
        if w <= 0.0 or h <= 0.0:
            raise PbrmapError(f"line {lineno}: box width and height must be positive, got w={w} h={h}", path)
        frames.append(int(frame_f))
        values.append((x, y, w, h, score))
    if not frames:
        return MotDetections(np.empty(0, np.int64), np.empty((0, 4)), np.empty(0))
    fr = np.asarray(frames, dtype=np.int64)
    v = np.asarray(values, dtype=np.float64)
    order = np.argsort(fr, kind="stable")
    fr, v = fr[order], v[order]
    boxes = np.column_stack((v[:, 0], v[:, 1], v[:, 0] + v[:, 2], v[:, 1] + v[:, 3]))
    return MotDetections(fr, boxes, v[:, 4].copy())


def format_tracks(frame: int, ids: IntArray, boxes: FloatArray) -> list[str]:
    """MOT track lines ``frame,id,x,y,w,h,1,-1,-1,-1`` (``%.2f``) for corner boxes (K, 4)."""
    wh = boxes[:, 2:4] - boxes[:, 0:2]
    return [
        f"{frame:d},{i:d},{b[0]:.2f},{b[1]:.2f},{s[0]:.2f},{s[1]:.2f},1,-1,-1,-1\n"
        for i, b, s in zip(ids.tolist(), boxes.tolist(), wh.tolist(), strict=True)
    ]


def write_tracks(path: str | Path, lines: Iterable[str]) -> None:
    """Write track lines (from :func:`format_tracks`) to ``path`` atomically."""
    with atomic_open(path) as fh:
        fh.writelines(lines)
