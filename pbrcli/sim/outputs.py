"""What ``pbrmap simulate`` writes, and taking it back when a run does not finish.

A simulated survey is a set: the log, its truth JSON, and beside the truth
the meshes folder, the true trajectory (``.poses.npy``), the true boxes
(``.boxes.npz``) and, closed-loop, the live decisions (``.decisions.jsonl``).
Each file is written atomically, but the set is written one file after
another; a run stopped in between (Ctrl-C, an error) would leave a log
without its truth, or a truth beside the log of another run. The set is
therefore removed when the run does not finish: what this run wrote (by
modification time), not an older file it had not reached.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import time
from collections.abc import Iterator
from pathlib import Path


def default_truth_path(log_path: Path) -> Path:
    """``<stem>.truth.json`` beside the log, ``stem`` the log's name up to its first dot."""
    base = log_path.name.split(".")[0] or "log"
    return log_path.parent / f"{base}.truth.json"


def output_paths(log_path: Path, truth_path: Path) -> list[Path]:
    """Every path of a simulated survey's set (log, truth and what the truth names beside it)."""
    stem = truth_path.name[:-5] if truth_path.name.endswith(".json") else truth_path.name
    folder = truth_path.parent
    return [log_path, log_path.with_name(log_path.name.split(".")[0] + ".decisions.jsonl"), truth_path,
            folder / f"{stem}.meshes", folder / f"{stem}.poses.npy", folder / f"{stem}.boxes.npz"]


def _written_since(path: Path, t0: float) -> bool:
    try:
        return os.stat(path).st_mtime >= t0
    except OSError:
        return False


@contextlib.contextmanager
def whole_outputs(log_path: Path, truth_path: Path) -> Iterator[None]:
    """Run the block; if it raises (KeyboardInterrupt included), remove what it wrote of the set, then re-raise."""
    # Whole seconds: some file systems keep modification times at that resolution.
    t0 = float(int(time.time()))
    try:
        yield
    except BaseException:
        for path in output_paths(log_path, truth_path):
            if _written_since(path, t0):
                with contextlib.suppress(OSError):
                    if path.is_dir():
                        shutil.rmtree(path)
                    else:
                        path.unlink()
        raise
