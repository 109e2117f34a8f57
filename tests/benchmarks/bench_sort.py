"""Benchmark of SORT on the 11 MOT15 training sequences (5,500 frames).

Prints frames per second, best of 3, for both parameter sets of the
conformance references (max_age 1 / min_hits 3 and 3 / 2, IoU 0.3):

* ``SortTracker.step`` calls only (what the original SORT times);
* the whole ``pbrmap track-boxes`` folder run, file reading and writing included;
* side by side in the same run, a per-track baseline written here with the
  original's architecture (one filter object per track with full 7x7 matrices
  and a Joseph-form update with a matrix inverse, Python loops over tracks).
  It is *not* the original SORT (which also pays filterpy's overheads); it
  shows what the batched block filter saves on this machine, today.

Asserts nothing about time. Run with ``python tests/benchmarks/bench_sort.py``
or ``python -m pytest -s tests/benchmarks/bench_sort.py``.
"""

from __future__ import annotations

import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
from click.testing import CliRunner
from scipy.optimize import linear_sum_assignment

from pbrcli.cli import cli
from pbrcli.io.mot import MotDetections, read_detections
from pbrcli.perception.sort import SortTracker, iou_matrix

SETS = {"default (1/3/0.3)": (1, 3), "a3h2 (3/2/0.3)": (3, 2)}
REPEATS = 3


class _PerTrackFilter:
    """One track's 7-state Kalman filter with full matrices (the baseline)."""

    F = np.eye(7)
    F[0, 4] = F[1, 5] = F[2, 6] = 1.0
    H = np.eye(4, 7)
    R = np.diag([1.0, 1.0, 10.0, 10.0])
    Q = np.diag([1.0, 1.0, 1.0, 1.0, 0.01, 0.01, 0.0001])
    P0 = np.diag([10.0, 10.0, 10.0, 10.0, 10000.0, 10000.0, 10000.0])

    def __init__(self, z: np.ndarray, tid: int) -> None:
        self.x = np.concatenate([z, np.zeros(3)])
        self.P = self.P0.copy()
        self.id = tid
        self.since = 0
        self.streak = 0

    def predict(self) -> np.ndarray:
        if self.x[2] + self.x[6] <= 0:
            self.x[6] = 0.0
        self.x = self.F @ self.x
        self.P = self.F @ self.P @ self.F.T + self.Q
        if self.since > 0:
            self.streak = 0
        self.since += 1
        return self.box()

    def update(self, z: np.ndarray) -> None:
        s = self.H @ self.P @ self.H.T + self.R
        k = self.P @ self.H.T @ np.linalg.inv(s)
        self.x = self.x + k @ (z - self.H @ self.x)
        ikh = np.eye(7) - k @ self.H
        self.P = ikh @ self.P @ ikh.T + k @ self.R @ k.T
        self.since = 0
        self.streak += 1

    def box(self) -> np.ndarray:
        w = np.sqrt(self.x[2] * self.x[3])
        h = self.x[2] / w
        return np.array([self.x[0] - w / 2, self.x[1] - h / 2, self.x[0] + w / 2, self.x[1] + h / 2])


def _to_z(b: np.ndarray) -> np.ndarray:
    w, h = b[2] - b[0], b[3] - b[1]
    return np.array([b[0] + w / 2, b[1] + h / 2, w * h, w / h])


class _PerTrackSort:
    """SORT with a Python list of per-track filters (the baseline)."""

    def __init__(self, max_age: int, min_hits: int, iou_threshold: float) -> None:
        self.max_age, self.min_hits, self.thr = max_age, min_hits, iou_threshold
        self.tracks: list[_PerTrackFilter] = []
        self.frame = 0
        self.next_id = 1

    def step(self, dets: np.ndarray) -> int:
        self.frame += 1
        with np.errstate(invalid="ignore"):
            pred = [t.predict() for t in self.tracks]
        keep = [i for i, p in enumerate(pred) if not np.isnan(p).any()]
        self.tracks = [self.tracks[i] for i in keep]
        matched: list[tuple[int, int]] = []
        if len(dets) and self.tracks:
            iou = iou_matrix(dets, np.array([pred[i] for i in keep]))
            above = iou > self.thr
            if above.sum(1).max() == 1 and above.sum(0).max() == 1:
                matched = list(zip(*np.nonzero(above), strict=True))
            else:
                d, t = linear_sum_assignment(-iou)
                matched = [(a, b) for a, b in zip(d, t, strict=True) if iou[a, b] >= self.thr]
        used = set()
        for d, t in matched:
            self.tracks[t].update(_to_z(dets[d]))
            used.add(d)
        for d in range(len(dets)):
            if d not in used:
                self.tracks.append(_PerTrackFilter(_to_z(dets[d]), self.next_id))
                self.next_id += 1
        n_out = 0
        for t in reversed(self.tracks):
            if t.since < 1 and (t.streak >= self.min_hits or self.frame <= self.min_hits):
                t.box()
                n_out += 1
        self.tracks = [t for t in self.tracks if t.since <= self.max_age]
        return n_out


def _frames(det_dir: Path) -> list[list[np.ndarray]]:
    seqs: list[MotDetections] = [read_detections(p) for p in sorted(det_dir.glob("*.txt"))]
    return [[b for _, b, _ in s.by_frame()] for s in seqs]


def _time_batched(seqs: list[list[np.ndarray]], max_age: int, min_hits: int) -> tuple[float, int]:
    seconds, rows = 0.0, 0
    for frames in seqs:
        tracker = SortTracker(max_age, min_hits, 0.3, report_startup_frames=True)
        t0 = time.perf_counter()
        for boxes in frames:
            rows += int(tracker.step(boxes).registered.sum())
        seconds += time.perf_counter() - t0
    return seconds, rows


def _time_baseline(seqs: list[list[np.ndarray]], max_age: int, min_hits: int) -> tuple[float, int]:
    seconds, rows = 0.0, 0
    for frames in seqs:
        tracker = _PerTrackSort(max_age, min_hits, 0.3)
        t0 = time.perf_counter()
        for boxes in frames:
            rows += tracker.step(boxes)
        seconds += time.perf_counter() - t0
    return seconds, rows


def _time_command(det_dir: Path, max_age: int, min_hits: int) -> float:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        res = CliRunner().invoke(cli, ["track-boxes", str(det_dir), "-o", out,
                                       "--max-age", str(max_age), "--min-hits", str(min_hits)])
        seconds = time.perf_counter() - t0
    assert res.exit_code == 0, res.output
    return seconds


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def run(shared: Path) -> None:
    """Print the SORT figures for the MOT15 detections under ``shared``."""
    det_dir = shared / "conformance" / "sort-mot15" / "det"
    seqs = _frames(det_dir)
    n_frames = sum(len(f) for f in seqs)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\nSORT on MOT15 train: {len(seqs)} sequences, {n_frames} frames; "
          f"{os.cpu_count()} CPUs ({_cpu_model()}), load average {load:.2f}; best of {REPEATS}")
    for label, (max_age, min_hits) in SETS.items():
        fast = base = cmd = float("inf")
        rows_fast = rows_base = 0
        for _ in range(REPEATS):  # interleaved, so that load affects both alike
            s, rows_fast = _time_batched(seqs, max_age, min_hits)
            fast = min(fast, s)
            s, rows_base = _time_baseline(seqs, max_age, min_hits)
            base = min(base, s)
            cmd = min(cmd, _time_command(det_dir, max_age, min_hits))
        print(f"  {label}: step() {n_frames / fast:8.0f} frames/s | whole command "
              f"{n_frames / cmd:8.0f} frames/s | per-track baseline {n_frames / base:7.0f} frames/s "
              f"| step() is {base / fast:.1f}x the baseline (rows {rows_fast} vs {rows_base})")


def test_sort_frames_per_second(shared_dir: Path) -> None:
    run(shared_dir)


if __name__ == "__main__":
    run(Path(__file__).resolve().parents[2].parent / "shared")
