"""Damaged logs: inspect, replay and reconstruct end with partial results and a warning, or one clear error.

Damaged copies of two simulated logs (a ROS 1 bag and a ROS 2 MCAP bag) are
made by :mod:`faults`: truncations at seeded random offsets and in the middle
of a chunk and of the index, flipped bytes, a chunk cut out, a ROS 2 bag whose
metadata.yaml is missing or wrong, and a split bag missing a part. Each
command runs as a subprocess with a timeout. Every run must end ``complete``,
``partial`` (results and a warning saying what was lost) or ``error`` (exit 1,
one ``pbrmap: error:`` line): never a hang, a traceback, an internal error, a
temporary file left behind or a final file that does not parse. The counts are
printed (``-s``) and written to test-output/reliability.json.
"""

from __future__ import annotations

import json
import shutil
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import faults
import numpy as np
import pytest
from faults import Outcome

pytestmark = pytest.mark.slow

TIMEOUT_S = 120.0


def _ros1_cases(src: Path, out: Path, rng: np.random.Generator) -> dict[str, list[Path]]:
    recs = faults.records_of(src)
    size = src.stat().st_size
    chunks = [r for r in recs if r.kind == "chunk"]
    index_start = next(r.start for r in recs if r.kind in ("connection", "chunk_info") and r.start > chunks[-1].start)
    header = next(r for r in recs if r.kind == "bag_header")
    d = out / "ros1"
    d.mkdir()
    cases: dict[str, list[Path]] = {}

    def put(name: str, make: Callable[[Path], Path]) -> None:
        cases[f"ros1 {name}"] = [make(d / f"{name.replace(' ', '_')}.bag")]

    put("truncated after the bag header", lambda p: faults.write_truncated(src, p, chunks[0].start))
    put("truncated mid first chunk", lambda p: faults.write_truncated(src, p, chunks[0].middle))
    put("truncated mid last chunk", lambda p: faults.write_truncated(src, p, chunks[-1].middle))
    put("truncated mid index", lambda p: faults.write_truncated(src, p, (index_start + size) // 2))
    put("truncated 8 bytes short", lambda p: faults.write_truncated(src, p, size - 8))
    for k, off in enumerate(sorted(rng.integers(64, size, 3))):
        put(f"truncated at random {k} ({off})", lambda p, off=int(off): faults.write_truncated(src, p, off))
    put("bytes flipped mid chunk", lambda p: faults.write_flipped(src, p, [chunks[1].middle], 64))
    put("chunk header flipped", lambda p: faults.write_flipped(src, p, [chunks[0].start + 4], 16))
    put("bag header flipped", lambda p: faults.write_flipped(src, p, [header.start + 4], 32))
    put("bytes flipped at random", lambda p: faults.write_flipped(src, p, sorted(rng.integers(0, size, 4)), 16))
    put("chunk removed", lambda p: faults.write_without(src, p, chunks[1]))
    return cases


def _mcap_cases(src: Path, out: Path, rng: np.random.Generator) -> dict[str, list[Path]]:
    inner = faults.bag_file(src)
    recs = faults.records_of(inner)
    size = inner.stat().st_size
    chunks = [r for r in recs if r.kind == "chunk"]
    data_end = next(r for r in recs if r.kind == "data_end")
    cases: dict[str, list[Path]] = {}

    def put(name: str, damage: Callable[[Path, Path], object]) -> None:
        folder = out / "ros2" / name.replace(" ", "_")
        faults.copy_bag_folder(src, folder)
        damage(src / inner.name, folder / inner.name)
        cases[f"ros2-mcap {name}"] = [folder]

    put("truncated mid chunk", lambda s, p: faults.write_truncated(s, p, chunks[1].middle))
    put("truncated mid last chunk", lambda s, p: faults.write_truncated(s, p, chunks[-1].middle))
    put("truncated mid summary", lambda s, p: faults.write_truncated(s, p, (data_end.end + size) // 2))
    put("truncated 4 bytes short", lambda s, p: faults.write_truncated(s, p, size - 4))
    for k, off in enumerate(sorted(rng.integers(64, size, 2))):
        put(f"truncated at random {k} ({off})", lambda s, p, off=int(off): faults.write_truncated(s, p, off))
    put("bytes flipped mid chunk", lambda s, p: faults.write_flipped(s, p, [chunks[2].middle], 64))
    put("chunk length flipped", lambda s, p: faults.write_flipped(s, p, [chunks[1].start + 1], 8))
    put("bytes flipped at random", lambda s, p: faults.write_flipped(s, p, sorted(rng.integers(0, size, 4)), 16))
    put("chunk removed", lambda s, p: faults.write_without(s, p, chunks[1]))

    def meta_case(name: str, edit: Callable[[Path], None]) -> None:
        folder = out / "ros2" / name.replace(" ", "_")
        faults.copy_bag_folder(src, folder)
        edit(folder / "metadata.yaml")
        cases[f"ros2-mcap {name}"] = [folder]

    meta_case("metadata.yaml missing", lambda m: m.unlink())
    meta_case("metadata.yaml not YAML", lambda m: m.write_text("rosbag2_bagfile_information: [unclosed\n\t:"))
    meta_case("metadata.yaml wrong storage", lambda m: m.write_text(
        m.read_text().replace("storage_identifier: mcap", "storage_identifier: sqlite3")))
    meta_case("metadata.yaml names a missing file", lambda m: m.write_text(
        m.read_text().replace(f"- {inner.name}", "- elsewhere.mcap")))
    meta_case("metadata.yaml truncated", lambda m: m.write_text(m.read_text()[: len(m.read_text()) // 2]))

    split = out / "ros2" / "split"
    parts = faults.write_split_ros2(src, split, parts=2)
    for k in (0, 1):
        folder = out / "ros2" / f"split_missing_part_{k}"
        shutil.copytree(split, folder)
        (folder / parts[k].name).unlink()
        cases[f"ros2-mcap split bag missing part {k}"] = [folder]
    return cases


def _check_outputs(o: Outcome, out: Path) -> None:
    o.problems += [f"temporary file left: {p}" for p in faults.leftovers(out)]
    o.problems += [f"half-written: {p}" for p in faults.unparsable(out)]


def _replay(case: str, logs: list[Path], run: Path) -> Outcome:
    o = faults.classify("replay", case, faults.run_pbrmap(
        ["replay", *map(str, logs), "-o", str(run), "-q", "--no-recording"], TIMEOUT_S))
    _check_outputs(o, run)
    if o.kind in ("complete", "partial"):
        info = json.loads((run / "run.json").read_text())
        if o.kind == "partial" and not info["summary"]["warnings"]:
            o.problems.append("a partial replay whose run.json lists no warning")
    elif (run / "run.json").exists():
        o.problems.append("a failed replay left run.json (it would look complete)")
    return o


def _reconstruct(case: str, logs: list[Path], good_run: Path, run: Path) -> Outcome:
    shutil.copytree(good_run, run)
    faults.point_log_at(run, logs)
    o = faults.classify("reconstruct", case, faults.run_pbrmap(
        ["reconstruct", str(run), "-q", "-j", "1", *faults.FAST_RECONSTRUCTION], TIMEOUT_S))
    _check_outputs(o, run)
    return o


@pytest.fixture(scope="module")
def good_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[faults.SimLog, Path]]:
    """Per format: the simulated log and a RUN of it with one target ready to reconstruct."""
    from pbrcli.config import Config
    from pbrcli.pipeline.source import replay_log

    root = tmp_path_factory.getbasetemp() / "reliability_logs"
    out = {}
    for fmt in ("ros1", "ros2-mcap"):
        log = faults.sim_log(root, fmt)
        run = tmp_path_factory.mktemp(f"good_{fmt}") / "RUN"
        replay_log([log.path], run, Config(), record=False)
        faults.mark_converged(run, log.truth)
        out[fmt] = (log, run)
    return out


def test_damaged_logs_give_partial_results_or_one_clear_error(
        good_runs: dict[str, tuple[faults.SimLog, Path]], tmp_path: Path, test_output: Path) -> None:
    rng = np.random.default_rng(20261212)
    cases = _ros1_cases(good_runs["ros1"][0].path, tmp_path, rng)
    cases |= _mcap_cases(good_runs["ros2-mcap"][0].path, tmp_path, rng)
    outcomes: list[Outcome] = []
    def one_case(n: int, case: str, logs: list[Path]) -> list[Outcome]:
        before = faults.snapshot(logs)
        fmt = "ros1" if case.startswith("ros1") else "ros2-mcap"
        out = [faults.classify("inspect", case, faults.run_pbrmap(["inspect", *map(str, logs)], TIMEOUT_S)),
               _replay(case, logs, tmp_path / "runs" / f"{n}"),
               _reconstruct(case, logs, good_runs[fmt][1], tmp_path / "recon" / f"{n}")]
        if faults.snapshot(logs) != before:
            out[-1].problems.append("the damaged log was changed by a command")
        return out

    # Two cases at a time (each in its own folders): the commands are subprocesses, and CI has two cores.
    with ThreadPoolExecutor(max_workers=2) as pool:
        for result in pool.map(lambda item: one_case(item[0], *item[1]), enumerate(cases.items())):
            outcomes += result

    table = Counter((o.command, o.kind) for o in outcomes)
    summary = {
        "damaged_logs": len(cases),
        "runs": len(outcomes),
        "by_command": {c: {k: table[(c, k)] for k in ("complete", "partial", "error", "bad") if table[(c, k)]}
                       for c in ("inspect", "replay", "reconstruct")},
        "cases": {case: {o.command: o.kind + (f" ({o.why})" if o.why else "") + (f" {o.problems}" if o.problems else "")
                         for o in outcomes if o.case == case} for case in cases},
        "messages": {f"{o.case} / {o.command}": [ln[:240] for ln in (o.stderr + o.stdout).strip().splitlines()
                                                  if "warning" in ln.lower() or "error" in ln.lower()
                                                  or "NOT" in ln][:4]
                     for o in outcomes},
        "seconds": round(sum(o.seconds for o in outcomes), 1),
        "seconds_by_command": {c: round(sum(o.seconds for o in outcomes if o.command == c), 1)
                               for c in ("inspect", "replay", "reconstruct")},
    }
    report = test_output / "reliability.json"
    doc = json.loads(report.read_text()) if report.is_file() else {}
    doc["damaged_logs"] = summary
    report.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")
    print(f"\ndamaged logs: {len(cases)}; runs: {len(outcomes)} in {summary['seconds']} s")
    for c, kinds in summary["by_command"].items():
        print(f"  {c:<12} " + ", ".join(f"{v} {k}" for k, v in kinds.items()))
    failures = [f"{o.case} / {o.command}: {o.kind} {o.why} {o.problems} :: {o.stderr.strip()[-400:]}"
                for o in outcomes if o.kind == "bad" or o.problems]
    assert not failures, "\n".join(failures)
