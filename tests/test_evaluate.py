"""pbrmap evaluate on hand-made RUN folders with known answers."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pbrcli.evaluation.evaluate import evaluate, share_inside_cylinder
from pbrcli.evaluation.truth import TruthError, load_truth

DIGEST = "ab" * 32


def write_truth(folder: Path, digest: str = DIGEST) -> Path:
    pbrs = []
    for i, (x, y) in enumerate([(0.0, 0.0), (20.0, 0.0), (0.0, 20.0)], start=1):
        pbrs.append({"id": i, "centre": [x, y, 1.0], "alpha_deg": 20.0,
                     "b_cylinder": {"centre": [x, y], "radius": 0.8, "z_min": 0.0, "z_max": 2.0}})
    path = folder / "truth.json"
    path.write_text(json.dumps({"format_version": 1, "pbrs": pbrs, "log": {"sha256": digest}}))
    return path


def target(i: int, xy: tuple[float, float], states: list[str], cyl: bool = False) -> dict:
    return {"id": i, "state": states[-1], "centre": [xy[0], xy[1], 1.1],
            "states": [{"t": float(k), "state": s} for k, s in enumerate(states)],
            "b_cylinder": {"centre": list(xy), "radius": 1.0, "z_min": -0.1, "z_max": 2.2} if cyl else None}


TARGETS = [
    target(1, (0.3, 0.0), ["tracking", "converging", "converged", "mapped"], cyl=True),
    target(2, (20.2, 0.1), ["tracking", "converging", "converged"], cyl=True),
    target(3, (0.0, -0.4), ["tracking", "converging", "deregistered"]),  # a duplicate of PBR 1
    target(4, (50.0, 50.0), ["tracking", "deregistered"]),  # a false positive
]  # PBR 3 is missed


def write_run(folder: Path, targets: list[dict], digest: str = DIGEST) -> Path:
    folder.mkdir()
    (folder / "run.json").write_text(json.dumps({"format_version": 1, "log": {"paths": [], "sha256": digest}}))
    (folder / "targets.json").write_text(json.dumps({"format_version": 1, "targets": targets}))
    return folder


def test_known_answers(tmp_path: Path) -> None:
    truth = load_truth(write_truth(tmp_path))
    r = evaluate(TARGETS, truth)
    g, c, cd, m = (r["stages"][k] for k in ("generation", "converging", "converged", "mapped"))
    assert (g["precision"], g["recall"]) == (pytest.approx(0.75), pytest.approx(2 / 3))
    assert g["precision_one_to_one"] == pytest.approx(0.5) and g["duplicate_ids"] == [3]
    assert g["false_positive_ids"] == [4] and g["missed_pbrs"] == [3]
    assert (c["targets"], c["false_positive_ids"], c["duplicate_ids"]) == (3, [], [3])
    assert (cd["precision"], cd["recall"]) == (1.0, pytest.approx(2 / 3))
    assert (m["precision"], m["recall"]) == (1.0, pytest.approx(1 / 3))
    p1, p2, p3 = r["pbrs"]
    assert (p1["target_id"], p1["best_stage"]) == (1, "mapped")
    assert p1["centre_error"] == pytest.approx(np.hypot(0.3, 0.1))
    assert p1["horizontal_error"] == pytest.approx(0.3)
    assert (p2["best_stage"], p3["best_stage"]) == ("converged", None)


def test_no_targets_gives_zeros_with_reason(tmp_path: Path) -> None:
    r = evaluate([], load_truth(write_truth(tmp_path)))
    assert r["reason"] == "the RUN has no targets"
    assert r["stages"]["mapped"]["recall"] == 0.0 and r["stages"]["generation"]["precision"] is None


def test_share_inside_cylinder() -> None:
    pts = np.array([[0, 0, 1], [0.5, 0, 1], [2, 0, 1], [0, 0, 3]], dtype=float)
    assert share_inside_cylinder(pts, {"centre": [0, 0], "radius": 1.0, "z_min": 0, "z_max": 2}) == 0.5


def test_missing_field_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "t.json"
    bad.write_text(json.dumps({"pbrs": [{"id": 1, "centre": [0, 0, 0]}]}))
    with pytest.raises(TruthError, match=r"missing field 'pbrs\[0\]\.b_cylinder'"):
        load_truth(bad)


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pbrcli", "evaluate", *args], capture_output=True, text=True,
                          timeout=120)


def test_cli_writes_table_and_refuses_another_logs_truth(tmp_path: Path) -> None:
    run = write_run(tmp_path / "RUN", TARGETS)
    out = run_cli(str(run), "--truth", str(write_truth(tmp_path)))
    assert out.returncode == 0, out.stderr
    assert "| mapped | 100.0 % | 33.3 % | 100.0 % | 1 | 100.0 % | 100.0 % |" in out.stdout
    data = json.loads((run / "evaluation" / "evaluation.json").read_text())
    assert data["stages"]["generation"]["targets"] == 4
    other = tmp_path / "other"
    other.mkdir()
    out = run_cli(str(run), "--truth", str(write_truth(other, digest="cd" * 32)))
    assert out.returncode == 1 and "belongs to another log" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


def test_detection_precision_recall_and_worst_window() -> None:
    from pbrcli.evaluation.detections import score_frames

    box = np.array([[10.0, 10.0, 50.0, 50.0]])
    truth = {round(t, 6): box for t in np.arange(0.0, 40.0, 1.0)}
    frames = []
    for t in np.arange(0.0, 40.0, 1.0):
        if t < 20:  # first window: every box found, one false positive in every other frame
            boxes = np.vstack([box + 1.0, [[200, 200, 240, 240]]]) if int(t) % 2 else box + 1.0
        else:  # second window: half the boxes missed
            boxes = box if int(t) % 2 else np.zeros((0, 4))
        frames.append((float(t), boxes))
    frames.append((99.0, box))  # a stamp without a true frame is not scored
    r = score_frames(frames, truth, window_s=20.0, min_boxes=5)
    assert r["frames"] == 40 and r["windows"] == 2
    assert r["true_positives"] == 30 and r["false_positives"] == 10 and r["missed"] == 10
    assert r["precision"] == pytest.approx(0.75) and r["recall"] == pytest.approx(0.75)
    assert r["worst_precision"] == pytest.approx(20 / 30) and r["worst_recall"] == pytest.approx(0.5)
