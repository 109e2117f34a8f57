"""Logs are read-only inputs: every command leaves them byte-identical (and their mtimes), writing only its outputs.

Each command runs as a subprocess in an empty working folder, with HOME and
TMPDIR pointed at empty folders of the test, so that a write anywhere else
(beside the log, into the working folder, a cache in HOME, a temporary file
left in TMPDIR) shows up as a new path.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import faults
import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, faults.SimLog]:
    root = tmp_path_factory.getbasetemp() / "reliability_logs"
    return {fmt: faults.sim_log(root, fmt) for fmt in ("ros1", "ros2-mcap")}


def _all_paths(root: Path) -> set[str]:
    return {str(p) for p in root.rglob("*")}


@pytest.mark.parametrize("fmt", ["ros1", "ros2-mcap"])
def test_every_command_leaves_the_log_untouched_and_writes_only_its_output(
        logs: dict[str, faults.SimLog], tmp_path: Path, fmt: str) -> None:
    sim = logs[fmt]
    # A private copy (mtimes kept) so that nothing else touching the shared log can confuse the test.
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    if sim.path.is_dir():
        log = Path(shutil.copytree(sim.path, inputs / sim.path.name))
    else:
        log = Path(shutil.copy2(sim.path, inputs / sim.path.name))
    for side in sim.truth.parent.glob("tiny.truth*"):  # the truth file and the files it names
        if side.is_dir():
            shutil.copytree(side, inputs / side.name)
        else:
            shutil.copy2(side, inputs / side.name)
    truth = inputs / "tiny.truth.json"
    scenario = Path(shutil.copy2(sim.truth.parent / "tiny.toml", inputs / "tiny.toml"))
    det = inputs / "det.txt"
    det.write_text("1,-1,10,20,30,40,0.9,-1,-1,-1\n2,-1,11,21,30,40,0.9,-1,-1,-1\n3,-1,12,22,30,40,0.9,-1,-1,-1\n")
    out = tmp_path / "out"
    cwd, home, tmp = tmp_path / "cwd", tmp_path / "home", tmp_path / "tmpdir"
    for d in (out, cwd, home, tmp):
        d.mkdir()
    env = {"HOME": str(home), "TMPDIR": str(tmp), "MPLCONFIGDIR": str(home / ".mpl"), "DISPLAY": ""}
    run = out / "RUN"

    def step(args: list[str], writes: Path | None, ok: tuple[int, ...] = (0,)) -> None:
        before_inputs = faults.snapshot([inputs])
        before = _all_paths(tmp_path)
        code, o, e, _ = faults.run_pbrmap(args, 300.0, cwd=cwd, env=env)
        assert code in ok, f"{args}: exit {code}\n{o}\n{e}"
        assert "Traceback" not in e
        assert faults.snapshot([inputs]) == before_inputs, f"{args[0]} changed an input"
        new = _all_paths(tmp_path) - before
        stray = sorted(p for p in new if writes is None or not (p == str(writes) or p.startswith(f"{writes}/")))
        # MPLCONFIGDIR is named by the test; matplotlib's font cache there is not a stray write of pbrmap
        stray = [p for p in stray if not p.startswith(str(home / ".mpl"))]
        assert not stray, f"{args[0]} wrote outside {writes}: {stray[:5]}"
        assert not faults.leftovers(tmp_path), f"{args[0]} left temporary files"

    step(["inspect", str(log)], None)
    step(["inspect", "--json", str(log)], None)
    step(["replay", str(log), "-o", str(run), "-q"], run)
    (tid,) = faults.mark_converged(run, truth)
    step(["reconstruct", str(run), "-q", "-j", "1", *faults.FAST_RECONSTRUCTION], run)
    assert json.loads((run / "reconstructions" / str(tid) / "reconstruction.json").read_text())["status"] == "ok"
    if fmt != "ros1":
        return  # the commands below read only the RUN: the ROS 1 pass covers them
    step(["plan", str(run / "targets.json"), "--id", str(tid)], run)
    step(["report", str(run), "-q", "--surface", "convex_hull"], run)
    step(["evaluate", str(run), "--truth", str(truth)], run)
    step(["view", str(run)], None)
    step(["config"], None)
    step(["track-boxes", str(det), "-o", str(out / "tracks.txt")], out / "tracks.txt")
    step(["simulate", str(scenario), "-o", str(out / "sim" / "again.bag"), "-q"], out / "sim")
    step(["replay", str(log), "-o", str(run), "-q", "--no-recording"], run)  # replacing a RUN
    assert not any(tmp.iterdir()), f"temporary files left in TMPDIR: {list(tmp.iterdir())[:5]}"


@pytest.mark.parametrize("entry", ["report", "points", "plans", "reconstructions", "evaluation"])
def test_replay_never_deletes_a_folder_of_the_users_that_looks_like_part_of_a_run(tmp_path: Path,
                                                                                  entry: str) -> None:
    """-o naming a folder that holds only, say, a ``report/`` of the user's is refused, nothing deleted."""
    from pbrcli.errors import OutputError
    from pbrcli.pipeline.run_folder import prepare_run_folder

    folder = tmp_path / "mine"
    (folder / entry).mkdir(parents=True)
    (folder / entry / "thesis.txt").write_text("not pbrmap's")
    with pytest.raises(OutputError, match="not a RUN folder"):
        prepare_run_folder(folder)
    assert (folder / entry / "thesis.txt").read_text() == "not pbrmap's"
