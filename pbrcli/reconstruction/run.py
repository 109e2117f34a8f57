"""``pbrmap reconstruct``: every converged or mapped target of a RUN, in parallel processes.

For each target with a b-cylinder in state converged or mapped, a job is
built from the RUN (mapping spans from the motion decisions, log topics,
camera, T_b_c, configuration) and run by :func:`~pbrcli.reconstruction.target.reconstruct_target`
in a worker process (``spawn``: Open3D and fork do not mix). A worker
reports its progress through a queue to the parent, which draws one tqdm bar
per target. With ``reconstruction.reproducible`` (the default) every target
runs in a worker, even with ``--jobs 1``, and each worker is pinned to one
CPU before it first uses Open3D: Open3D's CPU kernels reduce over TBB
threads in an order that changes from run to run, and RGB-D odometry
amplifies the last-bit differences through the pose graph (measured on the
sample: poses 2 mm apart, clouds up to 0.11 m, alpha 11.9 vs 16.9 deg).
oneTBB sizes its thread pool from the process's CPU affinity when it
starts, so a pinned worker runs every kernel on one thread, in one order.
Workers take distinct CPUs, so parallel targets still use every core.
When every worker is done, the parent, the only writer of the
RUN's shared files, replaces each reconstructed target's points by its
compact cloud (``points/<id>.npy``), sets its state to mapped in
targets.json and adds the ``target_state`` event to events.jsonl.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing as mp
import os
import signal
import threading
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pbrcli import RUN_FORMAT_VERSION
from pbrcli.config import Config, config_to_dict
from pbrcli.errors import RunFolderError
from pbrcli.io.atomic import atomic_open, remove_temporaries, write_json
from pbrcli.io.clouds import read_ply
from pbrcli.pipeline.run_folder import RunFolder, jsonable, load_run
from pbrcli.reconstruction.frames import mapping_windows
from pbrcli.reconstruction.target import TargetJob, is_complete, reconstruct_target

#: Target states that are reconstructed.
RECONSTRUCTED_STATES = ("converged", "mapped")


@dataclass(frozen=True)
class Outcome:
    """What happened to one target: status ``ok``, ``failed`` or ``skipped``, the reason, point counts."""

    target_id: int
    status: str
    reason: str | None = None
    n_dense: int = 0
    n_compact: int = 0
    frames_used: int = 0
    seconds: float = 0.0


def build_jobs(run: RunFolder, cfg: Config, method: str, ids: Sequence[int] | None = None) -> list[TargetJob]:
    """One job per target to reconstruct (converged or mapped, with a b-cylinder; ``ids`` to choose)."""
    info = run.info
    roles = info.get("roles") or {}
    camera = info.get("camera")
    if not camera or "K" not in camera:
        raise RunFolderError("run.json has no camera model (the log had no CameraInfo?)", run.path / "run.json")
    T_b_c = np.asarray(info.get("T_b_c") or [], dtype=float)
    if T_b_c.shape != (4, 4) or not np.all(np.isfinite(T_b_c)):
        raise RunFolderError("run.json has no valid 4x4 T_b_c (camera mount)", run.path / "run.json")
    events = list(run.events())
    # The replay's recording id (pbrcli.pipeline.source): the clouds' .rrd files join its recording.
    sha = (info.get("log") or {}).get("sha256")
    recording_id = f"{sha}:{info.get('seed', cfg.seed)}" if sha else "pbrmap-replay"
    jobs = []
    for t in run.targets:
        tid = int(t["id"])
        if ids is not None and tid not in ids:
            continue
        if t.get("state") not in RECONSTRUCTED_STATES or not t.get("b_cylinder"):
            continue
        jobs.append(TargetJob(
            run_path=str(run.path), target_id=tid, b_cylinder=dict(t["b_cylinder"]),
            windows=mapping_windows(events, tid), log_paths=[str(p) for p in run.log_paths],
            color_topic=roles.get("color"), depth_topic=roles.get("depth"), camera=dict(camera),
            T_b_c=T_b_c.tolist(), config=config_to_dict(cfg), method=method,
            recording_id=recording_id, mount_source=str((info.get("mount") or {}).get("source", "config")),
            tf_static_topic=roles.get("tf_static"), tf_topic=roles.get("tf")))
    if ids is not None:
        missing = sorted(set(ids) - {j.target_id for j in jobs})
        if missing:
            raise RunFolderError(f"target {missing[0]} is not converged or mapped with a b-cylinder",
                                 run.path / "targets.json")
    return jobs


class WorkerStopped(BaseException):
    """Raised in a worker by SIGTERM during a target: its atomic writes remove their temporary files."""


_IN_JOB = False


def _on_sigterm(signum: int, frame: Any) -> None:
    if _IN_JOB:
        raise WorkerStopped
    # Idle in the pool's loop: nothing half-written; leave quietly (no traceback).
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.kill(os.getpid(), signal.SIGTERM)


def _init_worker(cpus: Sequence[int] | None = None, counter: Any = None) -> None:
    # Ctrl-C at a terminal reaches the whole process group: only the parent handles it,
    # and stops the workers with SIGTERM, so a worker never prints a traceback of its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    if cpus and counter is not None and hasattr(os, "sched_setaffinity"):
        with counter.get_lock():
            k = counter.value
            counter.value += 1
        os.sched_setaffinity(0, {cpus[k % len(cpus)]})


def usable_cpus() -> list[int]:
    """The CPUs this process may run on (all of them where the OS has no affinity call)."""
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def _worker(job: TargetJob, queue: Any) -> dict[str, Any]:
    global _IN_JOB

    def progress(stage: str, done: int, total: int) -> None:
        queue.put((job.target_id, stage, done, total))

    _IN_JOB = True
    try:
        return reconstruct_target(job, progress)
    finally:
        _IN_JOB = False


def _outcome(job: TargetJob, report: dict[str, Any]) -> Outcome:
    pts = report.get("points") or {}
    return Outcome(job.target_id, str(report["status"]), report.get("reason"), int(pts.get("dense", 0)),
                   int(pts.get("compact", 0)), int(report.get("frames_used", 0)),
                   float((report.get("timings_s") or {}).get("total", 0.0)))


class _Bars:
    """One tqdm bar per target, fed from (target, stage, done, total) messages."""

    def __init__(self, ids: Sequence[int], enabled: bool) -> None:
        self.bars: dict[int, Any] = {}
        if enabled:
            from tqdm import tqdm

            for pos, tid in enumerate(ids):
                self.bars[tid] = tqdm(total=1, position=pos, desc=f"target {tid}", leave=True,
                                      unit="frame", dynamic_ncols=True)

    def update(self, tid: int, stage: str, done: int, total: int) -> None:
        bar = self.bars.get(tid)
        if bar is None:
            return
        bar.set_description(f"target {tid} {stage}")
        bar.total = max(total, 1)
        bar.n = done
        bar.refresh()

    def close(self) -> None:
        for bar in self.bars.values():
            bar.close()


def _bar_progress(bars: _Bars, tid: int) -> Callable[[str, int, int], None]:
    def progress(stage: str, done: int, total: int) -> None:
        bars.update(tid, stage, done, total)

    return progress


def run_jobs(jobs: Sequence[TargetJob], n_jobs: int, progress: bool, pinned: bool = True) -> list[dict[str, Any]]:
    """Run the jobs, ``n_jobs`` processes at a time; reports in job order.

    ``pinned``: every job runs in a worker process pinned to one CPU (see the
    module text). Otherwise one job or ``n_jobs <= 1`` runs in this process.
    """
    bars = _Bars([j.target_id for j in jobs], progress)
    reports: dict[int, dict[str, Any]] = {}
    try:
        if not jobs:
            pass
        elif not pinned and (n_jobs <= 1 or len(jobs) <= 1):
            for job in jobs:
                reports[job.target_id] = reconstruct_target(job, _bar_progress(bars, job.target_id))
                bars.update(job.target_id, str(reports[job.target_id]["status"]), 1, 1)
        else:
            ctx = mp.get_context("spawn")
            held = _HeldSigint()
            with held, ctx.Manager() as manager:
                queue = manager.Queue()
                stop = threading.Event()

                def pump() -> None:
                    while not stop.is_set():
                        try:
                            msg = queue.get(timeout=0.2)
                        except Exception:  # queue.Empty, or the manager going away at the end
                            continue
                        bars.update(*msg)

                th = threading.Thread(target=pump, daemon=True)
                th.start()
                try:
                    cpus = usable_cpus() if pinned else None
                    with ProcessPoolExecutor(max_workers=max(1, min(n_jobs, len(jobs))), mp_context=ctx,
                                             initializer=_init_worker,
                                             initargs=(cpus, ctx.Value("i", 0))) as pool:
                        futures = {pool.submit(_worker, job, queue): job for job in jobs}
                        try:
                            held.release()  # a Ctrl-C during the start-up is raised here
                            for fut in as_completed(futures):
                                tid = futures[fut].target_id
                                reports[tid] = fut.result()
                                stop_status = str(reports[tid]["status"])
                                queue.put((tid, stop_status, 1, 1))
                        except BaseException:
                            _stop_workers(pool, futures)
                            raise
                finally:
                    stop.set()
                    th.join()
                    while not queue.empty():  # what the pump had not drawn yet
                        bars.update(*queue.get_nowait())
    finally:
        bars.close()
    return [reports[j.target_id] for j in jobs]


class _HeldSigint:
    """Holds SIGINT back while the manager and the pool start, then raises it where workers can be stopped.

    A KeyboardInterrupt in the middle of ``Manager()`` or the pool's start
    can leave a child process that nothing will stop, and the interpreter's
    exit then waits for it for ever (measured: a ``kill -INT`` that landed
    1.5 s into a reconstruct on a loaded machine, and the command hung). So
    the signal is noted, and :meth:`release` raises it once the workers
    exist and :func:`_stop_workers` can reach them. Outside the main thread
    (no signal handlers there) it does nothing.
    """

    def __init__(self) -> None:
        self.pending = False
        self._old: Any = None
        self._active = False

    def __enter__(self) -> _HeldSigint:
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._note)
            self._active = True
        return self

    def _note(self, signum: int, frame: Any) -> None:
        self.pending = True

    def release(self) -> None:
        """Restore the earlier handler; raise KeyboardInterrupt if a Ctrl-C came meanwhile and it would have."""
        if not self._active:
            return
        signal.signal(signal.SIGINT, self._old)
        self._active = False
        if self.pending and self._old is signal.default_int_handler:
            raise KeyboardInterrupt

    def __exit__(self, *exc: object) -> None:
        if self._active:  # left before release (an error in the start-up): just restore
            signal.signal(signal.SIGINT, self._old)
            self._active = False


def _stop_workers(pool: ProcessPoolExecutor, futures: Mapping[Any, Any]) -> None:
    """Ctrl-C (or a failure) in the parent: stop the workers now rather than wait for every target.

    The workers ignore SIGINT (a Ctrl-C at a terminal reaches them too), so
    the parent alone decides; without this the pool's shutdown would wait for
    each worker to finish its target. SIGTERM raises :class:`WorkerStopped`
    in a worker busy with a target, so that its atomic writes remove their
    temporary files, and ends an idle worker quietly.
    """
    for fut in futures:
        fut.cancel()
    for proc in list(getattr(pool, "_processes", {}).values()):  # no public API to stop running workers
        with contextlib.suppress(Exception):
            proc.terminate()


def _replace_events(run_path: Path, new_events: list[dict[str, Any]]) -> None:
    """Rewrite events.jsonl atomically with ``new_events`` merged in ``t`` order (stable for ties)."""
    p = run_path / "events.jsonl"
    lines = p.read_text(encoding="utf-8").splitlines() if p.is_file() else []
    items = [(float(json.loads(line)["t"]), i, line) for i, line in enumerate(lines) if line.strip()]
    base = len(items)
    for k, ev in enumerate(new_events):
        items.append((float(ev["t"]), base + k, json.dumps(jsonable(ev), sort_keys=True)))
    items.sort(key=lambda x: (x[0], x[1]))
    with atomic_open(p) as fh:
        for _, _, line in items:
            fh.write(line + "\n")


def update_run(run: RunFolder, reports: Sequence[dict[str, Any]]) -> None:
    """Mark reconstructed targets mapped, with the compact cloud as their points (RUN files, atomically).

    Idempotent, so that a run stopped between a target's clouds and this
    update (full disk, Ctrl-C, kill) is completed by the next one, which
    passes the reports of complete reconstructions again: a target gets its
    ``target_state`` event once, and events.jsonl is written before
    targets.json (a target mapped in targets.json has its event).
    """
    events: list[dict[str, Any]] = []
    by_id = {int(t["id"]): t for t in run.targets}
    logged = {int(e["id"]) for e in run.events()
              if e.get("kind") == "target_state" and e.get("to") == "mapped" and "id" in e}
    changed = False
    for rep in reports:
        if rep.get("status") != "ok":
            continue
        tid = int(rep["target"])
        target = by_id[tid]
        compact = read_ply(run.path / "reconstructions" / str(tid) / "compact.ply")
        rel = f"points/{tid}.npy"
        with atomic_open(run.path / rel, "wb") as fh:
            np.save(fh, np.ascontiguousarray(compact.points.astype(np.float32)), allow_pickle=False)
        target["points_file"] = rel
        target["reconstruction"] = f"reconstructions/{tid}/reconstruction.json"
        changed = True
        if target.get("state") != "mapped":
            stamps = rep.get("frame_stamps") or [target.get("last_update_t") or 0.0]
            t = float(stamps[-1])
            if tid not in logged:
                events.append({"t": t, "kind": "target_state", "id": tid, "from": target.get("state"),
                               "to": "mapped", "reason": "reconstructed"})
            target.setdefault("states", []).append({"t": t, "state": "mapped"})
            target["state"] = "mapped"
    if events:
        _replace_events(run.path, events)
    if changed:
        write_json(run.path / "targets.json", {"format_version": RUN_FORMAT_VERSION, "targets": jsonable(run.targets)})


def reconstruct_run(run_path: str | Path, cfg: Config, method: str | None = None, n_jobs: int | None = None,
                    force: bool = False, ids: Sequence[int] | None = None, progress: bool = True,
                    echo: Callable[[str], None] | None = None) -> list[Outcome]:
    """Reconstruct the targets of a RUN; one :class:`Outcome` per target considered."""
    run = load_run(run_path)
    run.poses()  # a missing or damaged poses.npy: one RunFolderError here, not an error in every worker
    for folder in (run.path, run.path / "points"):  # what a killed update_run left half written
        remove_temporaries(folder)
    chosen = method or cfg.reconstruction.method
    jobs = build_jobs(run, cfg, chosen, ids)
    todo, outcomes, done = [], {}, []
    for job in jobs:
        if not force and is_complete(job.out_dir):
            outcomes[job.target_id] = Outcome(job.target_id, "skipped", "already reconstructed (use --force)")
            # an earlier run may have stopped before it updated the RUN: update_run completes it
            done.append(json.loads((job.out_dir / "reconstruction.json").read_text(encoding="utf-8")))
        else:
            todo.append(job)
    n = n_jobs if n_jobs is not None else (os.cpu_count() or 1)
    reports = run_jobs(todo, n, progress, pinned=cfg.reconstruction.reproducible)
    update_run(run, done + list(reports))
    for job, rep in zip(todo, reports, strict=True):
        outcomes[job.target_id] = _outcome(job, rep)
    return [outcomes[j.target_id] for j in jobs]
