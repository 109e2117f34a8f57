"""Full disks and read-only folders: a clear message naming the path, no partial file, nothing complete lost.

Real file systems where the test may mount them (a small tmpfs, remounted
read-only; root only, else skipped with the reason), and injected write
errors (os.fsync raising ENOSPC) that run anywhere.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import faults
import pytest

from pbrcli.config import Config
from pbrcli.errors import OutputError
from pbrcli.io import atomic
from pbrcli.io.atomic import write_json


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> faults.SimLog:
    return faults.sim_log(tmp_path_factory.getbasetemp() / "reliability_logs", "ros1")


def _pbrmap_lines(err: str) -> list[str]:
    """stderr lines of pbrmap itself (rerun's Rust logger adds its own, timestamped, lines)."""
    return [ln for ln in err.splitlines() if ln.startswith("pbrmap:")]


def _one_error(code: int | None, err: str, under: Path, problem: str) -> str:
    assert code == 1, err
    assert "Traceback" not in err, err
    lines = _pbrmap_lines(err)
    assert len(lines) == 1, err
    assert lines[0].startswith(f"pbrmap: error: {under}") and problem in lines[0], lines[0]
    return lines[0]


def _fail_fsync_after(monkeypatch: pytest.MonkeyPatch, n: int) -> list[int]:
    """Make the (n+1)-th and later os.fsync of a file raise ENOSPC; returns the call counter."""
    calls = [0]
    real = os.fsync

    def fsync(fd: int) -> None:
        calls[0] += 1
        if calls[0] > n and not os.path.isdir(f"/proc/self/fd/{fd}"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd)

    monkeypatch.setattr(atomic.os, "fsync", fsync)
    return calls


def test_an_injected_full_disk_keeps_the_previous_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "targets.json"
    write_json(target, {"v": 1})
    _fail_fsync_after(monkeypatch, 0)
    with pytest.raises(OutputError) as err:
        write_json(target, {"v": 2, "big": list(range(1000))})
    assert str(target) in str(err.value) and "no space left" in str(err.value)
    assert json.loads(target.read_text()) == {"v": 1}
    assert not faults.leftovers(tmp_path)


@pytest.mark.parametrize("after", [0, 2, 5])
def test_an_injected_full_disk_during_replay(sim: faults.SimLog, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                             after: int) -> None:
    from pbrcli.pipeline.source import replay_log

    run = tmp_path / "RUN"
    calls = _fail_fsync_after(monkeypatch, after)
    with pytest.raises(OutputError) as err:
        replay_log([sim.path], run, Config(), record=False)
    assert calls[0] > after
    assert str(run) in str(err.value) and "no space left" in str(err.value)
    assert not (run / "run.json").exists()  # never looks complete
    assert not faults.leftovers(tmp_path) and not faults.unparsable(tmp_path)


@pytest.mark.slow
def test_a_full_tmpfs_replay_and_reconstruct(sim: faults.SimLog, tmp_path: Path) -> None:
    mnt = tmp_path / "mnt"
    with faults.tmpfs(mnt, "200k"):
        run = mnt / "RUN"
        code, _, err, _ = faults.run_pbrmap(["replay", str(sim.path), "-o", str(run), "-q"])
        _one_error(code, err, run, "no space left on the device")
        assert not (run / "run.json").exists()
        assert not faults.leftovers(mnt) and not faults.unparsable(mnt)

    # Room for the RUN but not for its reconstruction: the RUN's files stay as they were.
    from pbrcli.pipeline.source import replay_log

    made = tmp_path / "made"
    replay_log([sim.path], made, Config(), record=False)
    faults.mark_converged(made, sim.truth)
    pages = sum(-(-f.stat().st_size // 4096) for f in made.rglob("*") if f.is_file())
    with faults.tmpfs(mnt, f"{(pages + 24) * 4}k"):
        run = Path(shutil.copytree(made, mnt / "RUN"))
        before = faults.snapshot([run])
        code, out, err, _ = faults.run_pbrmap(["reconstruct", str(run), "-q", "-j", "1", *faults.FAST_RECONSTRUCTION])
        assert code == 1 and "Traceback" not in err, err
        lines = _pbrmap_lines(err)
        assert len(lines) <= 1 and ("no space left" in (lines[0] if lines else out)), (out, err)
        assert str(run) in (lines[0] if lines else out)
        for name in ("targets.json", "events.jsonl", "run.json", "poses.npy", "config.toml"):
            assert (run / name).read_bytes() == before[str(run / name)][0], name
        assert not faults.leftovers(mnt) and not faults.unparsable(mnt)


@pytest.mark.slow
def test_a_read_only_folder_refuses_in_one_line_and_keeps_the_run(sim: faults.SimLog, tmp_path: Path) -> None:
    mnt = tmp_path / "ro"
    with faults.tmpfs(mnt, "4m"):
        run = mnt / "RUN"
        code, _, err, _ = faults.run_pbrmap(["replay", str(sim.path), "-o", str(run), "-q", "--no-recording"])
        assert code == 0, err
        faults.mark_converged(run, sim.truth)
        faults.remount(mnt, "ro")
        before = faults.snapshot([mnt])
        for args in (["replay", str(sim.path), "-o", str(run), "-q"],
                     ["replay", str(sim.path), "-o", str(mnt / "other"), "-q"],
                     ["reconstruct", str(run), "-q", "-j", "1", *faults.FAST_RECONSTRUCTION],
                     ["report", str(run), "-q"]):
            code, out, err, _ = faults.run_pbrmap(args)
            assert code == 1 and "Traceback" not in err, (args, out, err)
            lines = _pbrmap_lines(err)
            text = lines[0] if lines else out
            assert len(lines) <= 1 and str(mnt) in text and "read-only" in text.lower(), (args, out, err)
        assert faults.snapshot([mnt]) == before


def test_an_output_whose_parent_is_a_file(sim: faults.SimLog, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code, _, err, _ = faults.run_pbrmap(["replay", str(sim.path), "-o", str(blocker / "RUN"), "-q"])
    _one_error(code, err, blocker, "")
    assert blocker.read_text() == "not a folder"
    src = tmp_path / "det.txt"
    src.write_text("1,-1,10,20,30,40,0.9,-1,-1,-1\n")
    code, _, err, _ = faults.run_pbrmap(["track-boxes", str(src), "-o", str(blocker / "tracks.txt")])
    _one_error(code, err, blocker, "")
    shutil.rmtree(tmp_path / "nothing", ignore_errors=True)
