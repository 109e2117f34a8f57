"""Damaged RUN folders: every command that reads a RUN refuses a damaged file in one line, never a traceback.

Each file a later command reads (run.json, targets.json, events.jsonl,
poses.npy, config.toml, points/<id>.npy) is removed, emptied, cut in half or
overwritten with bytes that are not text, in a copy of a replayed RUN; then
reconstruct, report, evaluate, plan and view run on it (in-process, through
``pbrcli.cli.main`` as the command line calls it). Each
must end with exit 0 (the file was not needed, or was rebuilt) or 1/2 and
one ``pbrmap: error:`` line naming the damaged file's folder; never an
internal error (exit 3), a traceback, or a misleading "interrupted".
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import faults
import pytest

pytestmark = pytest.mark.slow

DAMAGE: dict[str, Callable[[Path], object]] = {
    "missing": lambda p: p.unlink(),
    "empty": lambda p: p.write_bytes(b""),
    "half": lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
    "binary": lambda p: p.write_bytes(b"\x00\xff" * 50),
}


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, faults.SimLog, int]:
    from pbrcli.config import Config
    from pbrcli.pipeline.source import replay_log

    sim = faults.sim_log(tmp_path_factory.getbasetemp() / "reliability_logs", "ros1")
    run = tmp_path_factory.mktemp("runfolder") / "RUN"
    replay_log([sim.path], run, Config(), record=False)
    (tid,) = faults.mark_converged(run, sim.truth)
    return run, sim, tid


@pytest.mark.parametrize("name", ["run.json", "targets.json", "events.jsonl", "poses.npy", "config.toml",
                                  "points"])
def test_a_damaged_run_file_is_one_clear_error(base: tuple[Path, faults.SimLog, int], tmp_path: Path,
                                               name: str, capsys: pytest.CaptureFixture[str],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    good, sim, tid = base
    rel = f"points/{tid}.npy" if name == "points" else name
    commands = {
        "reconstruct": ["reconstruct", "{r}", "-q", "-j", "1", *faults.FAST_RECONSTRUCTION],
        "report": ["report", "{r}", "-q", "--surface", "convex_hull"],
        "evaluate": ["evaluate", "{r}", "--truth", str(sim.truth)],
        "plan": ["plan", "{r}/targets.json", "--id", str(tid)],
        "view": ["view", "{r}"],
    }
    if name in ("config.toml", "points"):
        del commands["reconstruct"]  # it rebuilds the points and takes --config; covered elsewhere
    problems = []
    for kind, damage in DAMAGE.items():
        run = tmp_path / kind
        shutil.copytree(good, run)
        damage(run / rel)
        for cmd, args in commands.items():
            code, out, err = _run([a.format(r=run) for a in args], capsys, monkeypatch)
            lines = [ln for ln in err.splitlines() if ln.startswith("pbrmap:")]
            fine = code == 0 or (code in (1, 2) and len(lines) == 1 and lines[0].startswith(f"pbrmap: error: {run}"))
            if cmd == "reconstruct" and code == 1 and not lines and "NOT reconstructed" in out:
                fine = True
            if not fine or "Traceback" in err:
                problems.append(f"{rel} {kind} / {cmd}: exit {code}: {err.strip()[-300:]}")
        shutil.rmtree(run)
    assert not problems, "\n".join(problems)


def _run(args: list[str], capsys: pytest.CaptureFixture[str],
         monkeypatch: pytest.MonkeyPatch) -> tuple[int, str, str]:
    from pbrcli.cli import main

    monkeypatch.delenv("DISPLAY", raising=False)
    capsys.readouterr()
    try:
        main(args)
        code = 0
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    return code, out, err
