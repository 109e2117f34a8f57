"""SORT conformance: the original SORT's outputs on the 11 MOT15 training sequences.

The references in ../shared/conformance/sort-mot15 were made with lap.lapjv;
we solve with scipy, which breaks ties between zero-IoU pairs differently, so
the id *labels* may differ: every reference row must be matched ID-agnostically
(IoU > 0.999) and the ids must pair one-to-one, judged by the folder's own
compare.py.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
from click.testing import CliRunner

from pbrcli.cli import cli
from pbrcli.io.mot import format_tracks, read_detections, write_tracks
from pbrcli.perception.sort import SortTracker, track_frames

SETS = {"ref_default": (1, 3), "ref_a3h2": (3, 2)}
# The order the original's glob returned the sequences in (README): its id
# counter ran on across them in this order.
GLOB_ORDER = ("TUD-Stadtmitte ETH-Bahnhof KITTI-13 ADL-Rundle-6 KITTI-17 PETS09-S2L1 "
              "Venice-2 ADL-Rundle-8 ETH-Sunnyday TUD-Campus ETH-Pedcross2").split()


def _compare_module(folder: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location("sort_mot15_compare", folder / "compare.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def mot15(shared_dir: Path) -> Path:
    folder = shared_dir / "conformance" / "sort-mot15"
    if not (folder / "compare.py").is_file():
        pytest.skip("sort-mot15 conformance data not present")
    return folder


@pytest.mark.parametrize("ref_set", sorted(SETS))
def test_track_boxes_reproduces_original_sort(mot15: Path, tmp_path: Path, ref_set: str) -> None:
    max_age, min_hits = SETS[ref_set]
    res = CliRunner().invoke(cli, ["track-boxes", str(mot15 / "det"), "-o", str(tmp_path),
                                   "--max-age", str(max_age), "--min-hits", str(min_hits)])
    assert res.exit_code == 0, res.output
    compare = _compare_module(mot15)
    refs = sorted((mot15 / ref_set).glob("*.txt"))
    assert len(refs) == 11
    for ref in refs:
        ref_rows, bad_ref = compare.read_mot(str(ref))
        cand_rows, bad_cand = compare.read_mot(str(tmp_path / ref.name))
        assert bad_ref == bad_cand == 0
        r = compare.compare_seq(ref_rows, cand_rows, 1e-3, 0.999)
        assert r["cand_rows"] == r["ref_rows"] > 0, ref.stem
        assert r["agnostic"] == r["ref_rows"], f"{ref.stem}: match_rate {r['agnostic'] / r['ref_rows']}"
        assert r["id_bijection"], ref.stem


@pytest.mark.parametrize("ref_set", sorted(SETS))
def test_exact_rows_with_the_originals_id_counter(mot15: Path, tmp_path: Path, ref_set: str) -> None:
    """Carrying the counter in the original's order makes most (frame, id) rows exact.

    This checks the Kalman numbers to the printed 0.01 px, which the IoU > 0.999
    match alone would not. Measured: 0.9688 (default) and 0.9925 (a3h2); the
    original itself with scipy instead of lap gave 0.973 and 0.970.
    """
    max_age, min_hits = SETS[ref_set]
    next_id = 1
    for seq in GLOB_ORDER:
        tracker = SortTracker(max_age, min_hits, 0.3, report_startup_frames=True, first_id=next_id)
        frames = read_detections(mot15 / "det" / f"{seq}.txt").by_frame()
        lines = [ln for f, t in track_frames(frames, tracker) for ln in format_tracks(f, t.ids, t.boxes)]
        write_tracks(tmp_path / f"{seq}.txt", lines)
        next_id = tracker.next_id
    compare = _compare_module(mot15)
    exact = total = 0
    for seq in GLOB_ORDER:
        ref_rows, _ = compare.read_mot(str(mot15 / ref_set / f"{seq}.txt"))
        cand_rows, _ = compare.read_mot(str(tmp_path / f"{seq}.txt"))
        r = compare.compare_seq(ref_rows, cand_rows, 1e-3, 0.999)
        exact += r["exact"]
        total += r["ref_rows"]
    assert exact / total > 0.95


@pytest.mark.parametrize(("ref_set", "solver_calls"), [("ref_default", 2376), ("ref_a3h2", 2913)])
def test_solver_would_be_called_as_often_as_in_the_original(
        mot15: Path, monkeypatch: pytest.MonkeyPatch, ref_set: str, solver_calls: int) -> None:
    """The README counts the original's solver calls: frames whose thresholded IoU
    matrix is not one-to-one, including those with no pair above the threshold
    (which we skip without solving). The same frames must reach that point here."""
    import pbrcli.perception.sort as sort_module

    original = sort_module.associate
    counts = {"not_one_to_one": 0}

    def counting(iou: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
        above = iou > threshold
        if not (above.sum(axis=1).max() == 1 and above.sum(axis=0).max() == 1):
            counts["not_one_to_one"] += 1
        return original(iou, threshold)

    monkeypatch.setattr(sort_module, "associate", counting)
    max_age, min_hits = SETS[ref_set]
    for det in sorted((mot15 / "det").glob("*.txt")):
        tracker = SortTracker(max_age, min_hits, 0.3, report_startup_frames=True)
        for _, boxes, scores in read_detections(det).by_frame():
            tracker.step(boxes, scores)
    assert counts["not_one_to_one"] == solver_calls
