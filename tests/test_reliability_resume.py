"""A reconstruct that dies after a target's clouds are complete but before the RUN is updated
(full disk, kill) is completed by the next run: the same targets.json and events.jsonl as an
uninterrupted one, whichever RUN file the failure hit."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import faults
import pytest

from pbrcli.config import load_config
from pbrcli.errors import OutputError

pytestmark = pytest.mark.slow

CFG = ["reconstruction.refine_poses=false", "reconstruction.voxel_size=0.04", "reconstruction.compact_voxel=0.1"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, int]:
    """(a RUN ready to reconstruct, the same RUN reconstructed without a failure, the target id)."""
    from pbrcli.config import Config
    from pbrcli.pipeline.source import replay_log
    from pbrcli.reconstruction.run import reconstruct_run

    sim = faults.sim_log(tmp_path_factory.getbasetemp() / "reliability_logs", "ros1")
    base = tmp_path_factory.mktemp("resume") / "RUN"
    replay_log([sim.path], base, Config(), record=False)
    (tid,) = faults.mark_converged(base, sim.truth)
    ref = base.parent / "ref"
    shutil.copytree(base, ref)
    (o,) = reconstruct_run(ref, load_config(None, CFG), n_jobs=1, progress=False)
    assert o.status == "ok", o.reason
    return base, ref, tid


@pytest.mark.parametrize("fails", ["points", "targets.json", "events.jsonl"])
def test_the_rerun_completes_the_run_update(runs: tuple[Path, Path, int], tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch, fails: str) -> None:
    from pbrcli.io import atomic
    from pbrcli.reconstruction.run import reconstruct_run

    base, ref, tid = runs
    run = Path(shutil.copytree(base, tmp_path / "RUN"))
    real = atomic.atomic_path

    def failing(final: Any) -> Any:
        p = Path(final)
        hit = p.parent.name == "points" if fails == "points" else p.name == fails
        if hit and p.parent.parent.name != "reconstructions" and p.parent.name != str(tid):
            raise OutputError("no space left on the device", p)
        return real(final)

    with monkeypatch.context() as m:
        m.setattr(atomic, "atomic_path", failing)
        with pytest.raises(OutputError):
            reconstruct_run(run, load_config(None, CFG), n_jobs=1, progress=False)
    (o,) = reconstruct_run(run, load_config(None, CFG), n_jobs=1, progress=False)
    assert o.status in ("ok", "skipped")
    for name in ("targets.json", "events.jsonl", f"points/{tid}.npy"):
        assert (run / name).read_bytes() == (ref / name).read_bytes(), name
    assert not faults.leftovers(run)


def test_sigint_to_reconstruct_alone_stops_its_workers_too(tmp_path: Path,
                                                          tmp_path_factory: pytest.TempPathFactory) -> None:
    """``kill -INT PID`` (or SIGTERM) reaches the parent only: it must not wait for every target."""
    import json
    import signal
    import time

    from pbrcli.config import Config
    from pbrcli.pipeline.source import replay_log

    sim = faults.sim_log(tmp_path_factory.getbasetemp() / "reliability_logs", "ros1")
    run = tmp_path / "RUN"
    replay_log([sim.path], run, Config(), record=False)
    faults.mark_converged(run, sim.truth, distractor=True)
    # A fixed delay missed fast machines (an idle CI machine finished before 6 s): signal at a
    # share of this machine's own uninterrupted run time, measured on a copy of the RUN.
    import shutil

    probe = tmp_path / "probe"
    shutil.copytree(run, probe)
    probe_src = tmp_path / "unreconstructed"
    shutil.copytree(run, probe_src)
    flags = ["-q", "-j", "2", "--set", "reconstruction.refine_poses=false"]
    t_start = time.time()
    code, _, err, _ = faults.run_and_signal(["reconstruct", str(probe), *flags], 600.0, signal.SIGINT)
    assert code == 0, err[-800:]
    took = time.time() - t_start
    def reset() -> None:  # each try on a fresh copy of the RUN
        shutil.rmtree(run)
        shutil.copytree(probe_src, run)

    res = faults.signal_in_time(["reconstruct", str(run), *flags], took, (0.45, 0.3, 0.2), signal.SIGINT,
                                landed=lambda r: r.sent and r.code != 0, reset=reset, min_delay=1.5, group=False)
    code, err, signalled = res.code, res.err, res.started + res.delay
    assert res.sent and code != 0, "every try ended before the signal"
    assert code == 130 and err.strip().splitlines()[-1] == "pbrmap: interrupted", err[-800:]
    late = [str(p) for p in run.rglob("reconstruction.json")
            if p.stat().st_mtime > signalled + 1.0 and json.loads(p.read_text()).get("status") == "ok"]
    assert not late, f"workers went on after Ctrl-C and finished: {late}"
    # Every final file a later command reads is whole, and a worker stopped mid-write removed its
    # temporary file (SIGTERM raises WorkerStopped inside the target; its atomic writes clean up).
    assert not faults.unparsable(run)
    assert not faults.leftovers(run)
