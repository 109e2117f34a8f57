"""A simulated survey's set of outputs is whole or absent (pbrcli/sim/outputs.py)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from pbrcli.sim.outputs import default_truth_path, output_paths, whole_outputs


def _write_set(log: Path, truth: Path) -> None:
    log.write_bytes(b"bag")
    truth.write_text("{}")
    (truth.parent / "survey.truth.meshes").mkdir()
    (truth.parent / "survey.truth.meshes" / "pbr_1.ply").write_bytes(b"ply")
    (truth.parent / "survey.truth.poses.npy").write_bytes(b"npy")


def test_an_interrupted_run_leaves_none_of_what_it_wrote(tmp_path: Path) -> None:
    log = tmp_path / "survey.bag"
    truth = default_truth_path(log)
    assert truth == tmp_path / "survey.truth.json"
    older = tmp_path / "survey.truth.boxes.npz"
    older.write_bytes(b"an older run's boxes")
    os.utime(older, (1_000_000_000, 1_000_000_000))
    with pytest.raises(KeyboardInterrupt), whole_outputs(log, truth):
        _write_set(log, truth)
        raise KeyboardInterrupt
    assert sorted(p.name for p in tmp_path.iterdir()) == [older.name]  # not written by the run: kept


def test_a_finished_run_keeps_its_set(tmp_path: Path) -> None:
    log = tmp_path / "survey.bag"
    truth = default_truth_path(log)
    with whole_outputs(log, truth):
        _write_set(log, truth)
    assert all(p.exists() for p in output_paths(log, truth)[:1] + [truth])
    assert (tmp_path / "survey.truth.meshes" / "pbr_1.ply").is_file()
