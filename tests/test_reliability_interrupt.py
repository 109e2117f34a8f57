"""Interruptions: replay and reconstruct killed (SIGINT, SIGKILL) at seeded random moments, then rerun.

The final RUN must equal an uninterrupted one (targets.json and events.jsonl
byte-identical, reconstruction point counts equal), no final file may ever be
half-written (a later command would trust it), and Ctrl-C must end with one
line and exit status 130, worker processes of reconstruct included.
"""

from __future__ import annotations

import json
import shutil
import signal
from pathlib import Path

import faults
import numpy as np
import pytest

pytestmark = pytest.mark.slow

COMPARED = ("targets.json", "events.jsonl", "poses.npy", "config.toml")


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> faults.SimLog:
    return faults.sim_log(tmp_path_factory.getbasetemp() / "reliability_logs", "ros1")


def _check_interrupted(code: int | None, err: str, sent: bool, sig: int, folder: Path,
                       marker: Path | None = None) -> str:
    """Check how an interrupted command ended; 'finished' when it ended before the signal.

    ``marker`` is a path that exists once pbrmap has begun its work (the RUN
    folder replay makes, the reconstructions/ folder): a silent death by
    SIGINT is accepted only while it is absent.
    """
    assert code is not None, "hang after the signal"
    assert "Traceback" not in err, err[-2000:]
    assert not faults.unparsable(folder), faults.unparsable(folder)
    if not sent or (code in (0, 1) and "pbrmap: interrupted" not in err):
        # ended by itself (the signal, if sent, came as it exited)
        assert code in (0, 1), err
        return "finished"
    if (sig == signal.SIGINT and code == -signal.SIGINT and not err.strip()
            and marker is not None and not marker.exists()):
        # Python's own start (on a loaded machine it can take seconds) is not over: no handler yet,
        # nothing of pbrmap ran, the default action ends the process. Nothing to clean; the rerun checks.
        return "before start"
    if sig == signal.SIGINT:
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert code == 130, f"exit {code} after SIGINT: {err[-1000:]}"
        assert lines and lines[-1] == "pbrmap: interrupted", err[-1000:]
        assert len([ln for ln in lines if ln.startswith("pbrmap:")]) == 1, err[-1000:]
        assert not faults.leftovers(folder), faults.leftovers(folder)
    else:
        assert code == -signal.SIGKILL
    return "interrupted"


def _same_run(a: Path, b: Path) -> None:
    for name in COMPARED:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    ia, ib = json.loads((a / "run.json").read_text()), json.loads((b / "run.json").read_text())
    assert ia == ib
    pa = sorted(p.name for p in (a / "points").iterdir())
    assert pa == sorted(p.name for p in (b / "points").iterdir())
    for name in pa:
        assert np.array_equal(np.load(a / "points" / name), np.load(b / "points" / name)), name


def test_replay_killed_and_rerun_gives_the_same_run(sim: faults.SimLog, tmp_path: Path,
                                                     test_output: Path) -> None:
    ref = tmp_path / "ref"
    code, out, err, took = faults.run_pbrmap(["replay", str(sim.path), "-o", str(ref), "-q"])
    assert code == 0, err
    rng = np.random.default_rng(130)
    seen = {"interrupted": 0, "finished": 0, "before start": 0}
    for k, sig in enumerate([signal.SIGINT, signal.SIGKILL] * 2):
        run = tmp_path / f"run{k}"
        delay = float(rng.uniform(0.4, 0.9)) * took  # moments within the command's own run time
        code, _, err, sent = faults.run_and_signal(["replay", str(sim.path), "-o", str(run), "-q"], delay, sig)
        seen[_check_interrupted(code, err, sent, sig, run, marker=run)] += 1
        if sent and (run / "run.json").exists():
            _same_run(ref, run)  # killed after run.json, the last file: the RUN is complete
        code, _, err, _ = faults.run_pbrmap(["replay", str(sim.path), "-o", str(run), "-q"])
        assert code == 0, f"rerun after {signal.Signals(sig).name} at {delay:.2f} s: {err}"
        _same_run(ref, run)
        assert not faults.leftovers(run)
    _record(test_output, "replay", seen)
    assert seen["interrupted"] >= 2


def test_reconstruct_killed_and_rerun_gives_the_same_points(sim: faults.SimLog, tmp_path: Path,
                                                             test_output: Path) -> None:
    from pbrcli.config import Config
    from pbrcli.pipeline.source import replay_log

    base = tmp_path / "base"
    replay_log([sim.path], base, Config(), record=False)
    ids = faults.mark_converged(base, sim.truth, distractor=True)
    args = ["-q", "-j", "2", *faults.FAST_RECONSTRUCTION]
    ref = tmp_path / "ref"
    shutil.copytree(base, ref)
    code, out, err, took = faults.run_pbrmap(["reconstruct", str(ref), *args], 300)
    assert code in (0, 1), err
    ref_out = out
    rng = np.random.default_rng(131)
    seen = {"interrupted": 0, "finished": 0, "before start": 0}
    for k, sig in enumerate([signal.SIGINT, signal.SIGKILL, signal.SIGINT, signal.SIGKILL]):
        run = tmp_path / f"run{k}"
        shutil.copytree(base, run)
        delay = float(rng.uniform(0.2, 0.7)) * took
        code, _, err, sent = faults.run_and_signal(["reconstruct", str(run), *args], delay, sig)
        seen[_check_interrupted(code, err, sent, sig, run, marker=run / "reconstructions")] += 1
        code, out, err, _ = faults.run_pbrmap(["reconstruct", str(run), *args], 300)
        assert code in (0, 1) and "Traceback" not in err, err
        for name in ("targets.json", "events.jsonl"):
            assert (ref / name).read_bytes() == (run / name).read_bytes(), (name, out, ref_out)
        for tid in ids:
            a = json.loads((ref / "reconstructions" / str(tid) / "reconstruction.json").read_text())
            b = json.loads((run / "reconstructions" / str(tid) / "reconstruction.json").read_text())
            assert a["status"] == b["status"] and a.get("points") == b.get("points"), tid
        assert not faults.leftovers(run)
        assert not faults.unparsable(run)
    _record(test_output, "reconstruct", seen)
    assert seen["interrupted"] >= 2


@pytest.mark.parametrize("command", ["simulate", "report"])
def test_ctrl_c_in_other_commands_is_one_line_and_130(sim: faults.SimLog, tmp_path: Path, command: str) -> None:
    from pbrcli.config import Config
    from pbrcli.pipeline.source import replay_log

    if command == "simulate":
        out = tmp_path / "out"
        out.mkdir()
        args = ["simulate", str(sim.truth.parent / "tiny.toml"), "-o", str(out / "again.bag"), "-q"]
        ref_args = [*args[:3], str(tmp_path / "ref.bag"), "-q"]
    else:
        out = tmp_path / "RUN"
        replay_log([sim.path], out, Config(), record=False)
        faults.mark_converged(out, sim.truth)
        shutil.copytree(out, tmp_path / "ref")
        args = ["report", str(out), "-q"]
        ref_args = ["report", str(tmp_path / "ref"), "-q"]
    # How long it takes here, uninterrupted: the faster of two runs, since a first run also pays for
    # one-off caches (matplotlib builds its font cache in a fresh environment) that the signalled run
    # does not, and a delay from that would land after the command had ended.
    took = float("inf")
    for _ in range(2):
        code, _, err, t = faults.run_pbrmap(ref_args, 300)
        assert code == 0, err
        took = min(took, t)
    def reset() -> None:
        if command == "simulate" and any(out.iterdir()):  # a try finished: the whole set is there
            assert (out / "again.truth.json").is_file() and (out / "again.bag").is_file()
            shutil.rmtree(out)
            out.mkdir()

    res = faults.signal_in_time(
        args, took, (0.6, 0.4, 0.25), signal.SIGINT, reset=reset,
        landed=lambda r: _check_interrupted(r.code, r.err, r.sent, signal.SIGINT, out) == "interrupted")
    assert _check_interrupted(res.code, res.err, res.sent, signal.SIGINT, out) == "interrupted", \
        "every try ended before the signal"
    if command == "simulate":
        assert not any(out.iterdir()), list(out.iterdir())  # no half log, no truth of a log that is not there
    else:
        assert not (out / "report" / "index.html").exists() or not faults.unparsable(out)


def _record(test_output: Path, command: str, seen: dict[str, int]) -> None:
    print(f"\n{command}: {seen['interrupted']} runs interrupted, {seen['finished']} finished before the signal, "
          f"{seen['before start']} signalled before Python had started; every rerun gave the uninterrupted RUN")
    report = test_output / "reliability.json"
    doc = json.loads(report.read_text()) if report.is_file() else {}
    doc.setdefault("interruptions", {})[command] = seen
    report.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")
