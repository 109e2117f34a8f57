"""Benchmark of ``pbrmap replay``: speed as a multiple of real time, and peak memory against log length.

Writes two synthetic ROS 1 logs of the same flight (a UAV circling one rock,
30 Hz poses, 10 Hz logged detections, CameraInfo at 1 Hz, /tf_static), a
short one and one four times longer, and replays each in a fresh Python
process (so that the peak resident memory, ``ru_maxrss``, is the replay's
own), with and without the Rerun recording, side by side in one run; and
the shipped sample log ``sample_data/granite_dells.bag`` when it exists
(and any logs named in ``$PBRMAP_BENCH_LOGS``, separated by ``:``).
Imports are done before the clock starts; wall-clock and CPU time
(``process_time``, less sensitive to other load on a shared machine) are
both printed. With ``$PBRMAP_BENCH_BASELINE`` naming another source tree
(a folder holding a ``pbrcli`` package, e.g. ``git archive <commit> pbrcli |
tar -x -C DIR``), every replay is also run with that tree's code, alternating
with the current one, and the ratio of the two is printed: the side-by-side
comparison a shared machine needs. Prints the figures; asserts
nothing about time. Run with ``make bench`` or
``python tests/benchmarks/bench_replay.py``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]
SAMPLE_LOG = TESTS.parent / "sample_data" / "granite_dells.bag"
SHORT_S = 120.0
FACTOR = 4

_CHILD = r"""
import json, os, resource, sys, time, tracemalloc
if os.environ.get("PBRMAP_CHILD_TREE"):  # run another tree's pbrcli: put it first, bypass the editable install
    sys.meta_path[:] = [f for f in sys.meta_path if not getattr(f, "__module__", "").startswith("__editable__")]
    sys.path.insert(0, os.environ["PBRMAP_CHILD_TREE"])
import pbrcli.pipeline.source, pbrcli.io.logs, pbrcli.io.messages, pbrcli.io.roles
import pbrcli.perception.points, pbrcli.perception.sort, pbrcli.motion.supervisor, pbrcli.viz.rerun_recorder
import rerun, rosbags.highlevel
from pbrcli.config import Config
from pbrcli.pipeline.source import replay_log
log, run, record, trace = sys.argv[1], sys.argv[2], sys.argv[3] == "1", sys.argv[4] == "1"
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
if trace:
    tracemalloc.start()
t0, c0 = time.perf_counter(), time.process_time()
r = replay_log([log], run, Config(), record=record)
elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
peak_py = tracemalloc.get_traced_memory()[1] if trace else 0
print(json.dumps({"elapsed": elapsed, "cpu": cpu, "duration": r.info["end"] - r.info["start"],
                  "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, "base_kb": base,
                  "py_peak_bytes": peak_py, "frames": r.info["summary"]["frames_used"],
                  "targets": r.info["summary"]["targets_by_state"]}))
"""


def _replay(log: Path, run: Path, record: bool, trace: bool = False, tree: str = "") -> dict[str, float]:
    env = dict(os.environ, PBRMAP_CHILD_TREE=tree)
    out = subprocess.run([sys.executable, "-c", _CHILD, str(log), str(run), "1" if record else "0",
                          "1" if trace else "0"], capture_output=True, text=True, check=True, timeout=1800, env=env)
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def _row(label: str, r: dict[str, float], traced: dict[str, float], record: bool) -> str:
    return (f"{label:>9} {r['duration']:>7.0f}s {('yes' if record else 'no'):>6} {r['frames']:>6} "
            f"{r['elapsed']:>7.2f} {r['duration'] / r['elapsed']:>11.0f} {r['cpu']:>6.2f} "
            f"{r['duration'] / r['cpu']:>7.0f} {r['maxrss_kb'] / 1024:>9.0f} "
            f"{r['base_kb'] / 1024:>16.0f} {traced['py_peak_bytes'] / 2**20:>14.1f}")


def _median_run(runs: list[dict[str, float]]) -> dict[str, float]:
    """The run of median CPU time (its wall time, memory and all, so that a row is one real replay)."""
    return sorted(runs, key=lambda r: r["cpu"])[len(runs) // 2]


def _write_logs(folder: Path) -> list[Path]:
    sys.path.insert(0, str(TESTS))
    import replay_synth as rs

    logs = []
    for k, duration in enumerate((SHORT_S, SHORT_S * FACTOR)):
        logs.append(rs.write_log(folder / f"flight{k}.bag", rs.Flight(duration=duration), "ros1"))
    return logs


def test_replay_speed_and_memory() -> None:
    """Print replay speed (x real time) and peak memory for a short and a 4x longer log."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        logs = _write_logs(folder)
        baseline = os.environ.get("PBRMAP_BENCH_BASELINE", "")
        repeats = 3 if baseline else 1
        trees = [("current", "")] + ([("baseline", baseline)] if baseline else [])
        how = f"median CPU of {repeats} alternating runs each; baseline {baseline}" if baseline else "one run"
        print(f"\nreplay benchmark (load average {os.getloadavg()[0]:.1f}; 2 cores shared; {how})")
        print(f"{'code':>9} {'log':>8} {'record':>6} {'frames':>6} {'wall s':>7} {'x real time':>11} {'cpu s':>6} "
              f"{'x (cpu)':>7} {'maxrss MB':>9} {'after imports MB':>16} {'python peak MB':>14}")
        if SAMPLE_LOG.is_file():  # the shipped sample log (pbrmap simulate granite_dells), when made
            logs.append(SAMPLE_LOG)
        logs += [Path(p) for p in os.environ.get("PBRMAP_BENCH_LOGS", "").split(os.pathsep) if p]
        for log in logs:
            _replay(log, folder / "RUN", False)  # warm the page cache: the first read of a log is slower
            for record in (False, True):
                runs: dict[str, list[dict[str, float]]] = {name: [] for name, _ in trees}
                for _ in range(repeats):
                    for name, tree in trees:
                        runs[name].append(_replay(log, folder / "RUN", record, tree=tree))
                rows = {name: _median_run(runs[name]) for name, _ in trees}
                for name, tree in trees:
                    traced = _replay(log, folder / "RUN", record, trace=True, tree=tree)
                    print(_row(name, rows[name], traced, record))
                if baseline:
                    cur, base = rows["current"], rows["baseline"]
                    print(f"{'ratio':>9} baseline / current: wall {base['elapsed'] / cur['elapsed']:.2f}x, "
                          f"cpu {base['cpu'] / cur['cpu']:.2f}x")


if __name__ == "__main__":
    test_replay_speed_and_memory()
