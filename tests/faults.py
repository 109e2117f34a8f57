"""Fault injection for the reliability tests: damaged copies of flight logs, and run outcomes.

Every helper writes a *new* file or folder and never touches its source:
the originals are simulated logs shared by many tests. Damage is placed by
the logs' own record structure (ROS 1 bag records, MCAP records) so that a
test can aim at the middle of a chunk or of the index, not only at a random
byte, and is reproducible from a seed.

Record layouts used here (format specifications, not library code):

- ROS 1 bag 2.0: the magic line ``#ROSBAG V2.0\\n`` then records
  ``<u32 header_len><header><u32 data_len><data>``; the header is fields
  ``<u32 len>name=value``; the field ``op`` says the kind (0x03 bag header,
  0x05 chunk, 0x04 index data, 0x07 connection, 0x06 chunk info).
- MCAP: an 8 byte magic, then records ``<u8 opcode><u64 length><content>``
  (0x06 chunk, 0x07 message index, 0x0E summary offset, 0x02 footer), then
  the magic again.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PBRMAP = [sys.executable, "-m", "pbrcli"]
TMP_SUFFIX = ".tmp-pbrmap"

ROS1_OPS = {0x02: "message", 0x03: "bag_header", 0x04: "index", 0x05: "chunk", 0x06: "chunk_info",
            0x07: "connection"}
MCAP_OPS = {0x01: "header", 0x02: "footer", 0x03: "schema", 0x04: "channel", 0x05: "message", 0x06: "chunk",
            0x07: "message_index", 0x08: "chunk_index", 0x09: "attachment", 0x0A: "attachment_index",
            0x0B: "statistics", 0x0C: "metadata", 0x0D: "metadata_index", 0x0E: "summary_offset",
            0x0F: "data_end"}


@dataclass(frozen=True)
class Record:
    """One record of a log file: its kind and its byte span ``[start, end)``."""

    kind: str
    start: int
    end: int

    @property
    def middle(self) -> int:
        """The byte half way through the record."""
        return (self.start + self.end) // 2


def _ros1_op(header: bytes) -> int:
    pos = 0
    while pos + 4 <= len(header):
        (n,) = struct.unpack_from("<I", header, pos)
        name, _, value = header[pos + 4: pos + 4 + n].partition(b"=")
        if name == b"op":
            return value[0]
        pos += 4 + n
    return -1


def ros1_records(data: bytes) -> list[Record]:
    """The top-level records of a ROS 1 bag (chunks are not opened)."""
    pos = len(b"#ROSBAG V2.0\n")
    out = []
    while pos + 4 <= len(data):
        (hlen,) = struct.unpack_from("<I", data, pos)
        header = data[pos + 4: pos + 4 + hlen]
        (dlen,) = struct.unpack_from("<I", data, pos + 4 + hlen)
        end = pos + 8 + hlen + dlen
        out.append(Record(ROS1_OPS.get(_ros1_op(header), "unknown"), pos, end))
        pos = end
    return out


def mcap_records(data: bytes) -> list[Record]:
    """The top-level records of an MCAP file (between the leading and trailing magic)."""
    pos = 8
    out = []
    while pos + 9 <= len(data) - 8:
        op = data[pos]
        (n,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + 9 + n
        out.append(Record(MCAP_OPS.get(op, "unknown"), pos, end))
        if op == 0x02:  # footer: only the closing magic follows
            break
        pos = end
    return out


def records_of(path: Path) -> list[Record]:
    """The records of a .bag or .mcap file."""
    data = path.read_bytes()
    return ros1_records(data) if path.suffix == ".bag" else mcap_records(data)


def content_start(path: Path, chunk: Record) -> int:
    """The offset of the first record inside an uncompressed chunk (ROS 1 or MCAP)."""
    with open(path, "rb") as fh:
        fh.seek(chunk.start)
        head = fh.read(64)
    if path.suffix == ".bag":
        (hlen,) = struct.unpack_from("<I", head, 0)
        return chunk.start + 8 + hlen
    (n,) = struct.unpack_from("<I", head, 9 + 28)  # the compression string's length
    return chunk.start + 9 + 40 + n


def write_truncated(src: Path, dst: Path, size: int) -> Path:
    """``dst``: the first ``size`` bytes of ``src`` (a recorder killed mid-write)."""
    with open(src, "rb") as fh:
        dst.write_bytes(fh.read(size))
    return dst


def write_flipped(src: Path, dst: Path, positions: Sequence[int], length: int = 8) -> Path:
    """``dst``: ``src`` with ``length`` bytes inverted (XOR 0xFF) at each of ``positions``."""
    data = bytearray(src.read_bytes())
    for p in positions:
        for i in range(p, min(p + length, len(data))):
            data[i] ^= 0xFF
    dst.write_bytes(bytes(data))
    return dst


def write_without(src: Path, dst: Path, span: Record) -> Path:
    """``dst``: ``src`` with the bytes of one record cut out (a lost chunk; later offsets shift)."""
    data = src.read_bytes()
    dst.write_bytes(data[: span.start] + data[span.end:])
    return dst


def copy_bag_folder(src: Path, dst: Path) -> Path:
    """A copy of a ROS 2 bag folder, to damage."""
    shutil.copytree(src, dst)
    return dst


def bag_file(folder: Path) -> Path:
    """The one storage file (.mcap or .db3) of a ROS 2 bag folder."""
    (f,) = sorted(p for p in folder.iterdir() if p.suffix in (".mcap", ".db3"))
    return f


def write_split_ros2(src: Path, dst: Path, parts: int = 2) -> list[Path]:
    """Rewrite a one-file ROS 2 MCAP bag as ``parts`` files split in time, with one metadata.yaml.

    rosbags writes one file per bag, so each part is written as its own bag
    and the parts' metadata is merged into a split bag's metadata (the
    layout rosbag2 writes with ``--max-bag-duration``).
    """
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer

    dst.mkdir()
    with AnyReader([src]) as reader:
        t0, t1 = reader.start_time, reader.end_time
        # integer nanoseconds: float64 cannot hold log times in ns exactly
        bounds = [t0 + (t1 + 1 - t0) * k // parts for k in range(parts + 1)]
        names = []
        metas = []
        for k in range(parts):
            part_dir = dst / f"part{k}"
            writer = Writer(part_dir, version=9, storage_plugin=StoragePlugin.MCAP)
            writer.open()
            conns = {}
            for c in reader.connections:
                conns[c.id] = writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data,
                                                    rihs01=c.digest, serialization_format="cdr")
            for c, t, raw in reader.messages():
                if bounds[k] <= t < bounds[k + 1]:
                    writer.write(conns[c.id], t, raw)
            writer.close()
            (f,) = list(part_dir.glob("*.mcap"))
            name = f"{dst.name}_{k}.mcap"
            f.rename(dst / name)
            metas.append(_yaml_load((part_dir / "metadata.yaml").read_text()))
            shutil.rmtree(part_dir)
            names.append(name)
    info = metas[0]["rosbag2_bagfile_information"]
    info["relative_file_paths"] = names
    files = []
    for name, m in zip(names, metas, strict=True):
        i = m["rosbag2_bagfile_information"]
        files.extend(dict(f, path=name) for f in i["files"])
    info["files"] = files
    info["message_count"] = sum(m["rosbag2_bagfile_information"]["message_count"] for m in metas)
    counts: dict[str, int] = {}
    for m in metas:
        for t in m["rosbag2_bagfile_information"]["topics_with_message_count"]:
            counts[t["topic_metadata"]["name"]] = counts.get(t["topic_metadata"]["name"], 0) + t["message_count"]
    for t in info["topics_with_message_count"]:
        t["message_count"] = counts[t["topic_metadata"]["name"]]
    last = metas[-1]["rosbag2_bagfile_information"]
    info["duration"]["nanoseconds"] = (last["starting_time"]["nanoseconds_since_epoch"]
                                       + last["duration"]["nanoseconds"]
                                       - info["starting_time"]["nanoseconds_since_epoch"])
    (dst / "metadata.yaml").write_text(yaml_dump(metas[0]))
    return [dst / n for n in names]


def _yaml_load(text: str) -> Any:
    from ruamel.yaml import YAML  # what rosbags itself reads metadata.yaml with

    return YAML(typ="safe").load(text)


def yaml_dump(obj: Any) -> str:
    """``obj`` as YAML text (safe representer)."""
    import io

    from ruamel.yaml import YAML

    buf = io.StringIO()
    YAML(typ="safe").dump(obj, buf)
    return buf.getvalue()


# --- running commands -------------------------------------------------------------------------


@dataclass
class Outcome:
    """How one command ended on one (damaged) input.

    ``kind`` is ``complete`` (exit 0, no warning), ``partial`` (exit 0 and a
    warning saying what was lost), ``error`` (one clear error: exit 1, an
    ``pbrmap: error:`` line or a target reported NOT reconstructed, no
    traceback), or ``bad`` (anything else: a hang, a traceback, an internal
    error, another exit status) with ``why``.
    """

    command: str
    case: str
    returncode: int | None
    stdout: str
    stderr: str
    seconds: float
    kind: str = ""
    why: str = ""
    problems: list[str] = field(default_factory=list)


def run_pbrmap(args: Sequence[str], timeout: float = 120.0, cwd: Path | None = None,
               env: dict[str, str] | None = None) -> tuple[int | None, str, str, float]:
    """Run ``pbrmap ARGS`` as a subprocess: (exit status or None on a hang, stdout, stderr, seconds)."""
    t0 = time.perf_counter()
    full_env = dict(os.environ, **(env or {}))
    full_env.setdefault("PYTHONHASHSEED", "0")
    proc = subprocess.Popen([*PBRMAP, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=cwd, env=full_env, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
        code: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        code = None
    return code, out, err, time.perf_counter() - t0


def classify(command: str, case: str, result: tuple[int | None, str, str, float]) -> Outcome:
    """Sort one run into complete / partial / error / bad (see :class:`Outcome`)."""
    code, out, err, seconds = result
    o = Outcome(command, case, code, out, err, seconds)
    err_lines = [ln for ln in err.splitlines() if ln.strip()]
    if code is None:
        o.kind, o.why = "bad", "hang (timeout)"
    elif "Traceback" in err or "Traceback" in out:
        o.kind, o.why = "bad", "traceback"
    elif code == 0:
        warned = any("warning" in ln.lower() for ln in err_lines + out.splitlines())
        o.kind = "partial" if warned else "complete"
    elif code == 1:
        errors = [ln for ln in err_lines if ln.startswith("pbrmap: error:")]
        not_done = [ln for ln in out.splitlines() if "NOT reconstructed" in ln]
        if len(errors) == 1 and len(err_lines) == len(errors) + sum("warning" in ln for ln in err_lines):
            o.kind = "error"
        elif command == "reconstruct" and not_done and not errors:
            o.kind = "error"
        else:
            o.kind, o.why = "bad", f"exit 1 without one clear error line: {err_lines[-3:]}"
    else:
        o.kind, o.why = "bad", f"exit status {code}: {err_lines[-1:] if err_lines else ''}"
    return o


def leftovers(folder: Path) -> list[str]:
    """Temporary files left under ``folder`` (an interrupted or failed write that was not cleaned)."""
    return sorted(str(p) for p in folder.rglob(f"*{TMP_SUFFIX}")) if folder.exists() else []


def unparsable(folder: Path) -> list[str]:
    """Final files under ``folder`` that a later command would fail to read (half-written)."""
    bad = []
    if not folder.exists():
        return bad
    for p in sorted(folder.rglob("*")):
        if not p.is_file() or p.name.endswith(TMP_SUFFIX):
            continue
        try:
            if p.suffix == ".json":
                json.loads(p.read_text())
            elif p.suffix == ".jsonl":
                for line in p.read_text().splitlines():
                    json.loads(line)
            elif p.suffix == ".npy":
                np.load(p, allow_pickle=False)
            elif p.suffix == ".toml":
                import tomllib

                tomllib.loads(p.read_text())
            elif p.suffix == ".ply":
                from pbrcli.io.clouds import read_ply

                read_ply(p)
        except Exception as exc:  # noqa: BLE001 - any failure to parse is what we look for
            bad.append(f"{p}: {type(exc).__name__}: {exc}")
    return bad


def snapshot(paths: Sequence[Path]) -> dict[str, tuple[bytes, int]]:
    """Every file under ``paths``: its bytes and its mtime (ns), to compare before and after."""
    out = {}
    for root in paths:
        files = sorted(f for f in root.rglob("*") if f.is_file()) if root.is_dir() else [root]
        for f in files:
            out[str(f)] = (f.read_bytes(), f.stat().st_mtime_ns)
    return out


def tree(folder: Path) -> set[str]:
    """Every path under ``folder`` (relative), files and folders."""
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


def point_log_at(run: Path, log_paths: Sequence[Path]) -> None:
    """Make a RUN name other log files (a RUN whose log was damaged after replay)."""
    info: dict[str, Any] = json.loads((run / "run.json").read_text())
    info["log"]["paths"] = [str(p.resolve()) for p in log_paths]
    (run / "run.json").write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")


def mark_converged(run: Path, truth: Path, distractor: bool = False) -> list[int]:
    """Give the target nearest the first true PBR the truth's b-cylinder and state converged; the ids changed.

    The tiny simulated survey is too short for a target to converge on its
    own (its rock deregisters as unverified), so reconstruction tests take the
    b-cylinder from the ground truth: what is tested is reading the log and
    writing the RUN. With ``distractor``, the target nearest the distractor
    gets a cylinder around it too (two targets: reconstruct runs workers).
    """
    doc = json.loads((run / "targets.json").read_text())
    t = json.loads(truth.read_text())
    wanted = [(np.asarray(t["pbrs"][0]["centre"][:2]), t["pbrs"][0]["b_cylinder"])]
    if distractor:
        d = t["distractors"][0]
        lo, hi = np.asarray(d["bbox"]["min"]), np.asarray(d["bbox"]["max"])
        wanted.append((np.asarray(d["centre"][:2]), {
            "centre": [float(v) for v in d["centre"][:2]], "radius": float(np.linalg.norm(hi[:2] - lo[:2]) / 2),
            "z_min": float(lo[2]), "z_max": float(hi[2])}))
    ids = []
    for centre, cyl in wanted:
        free = [x for x in doc["targets"] if int(x["id"]) not in ids]
        best = min(free, key=lambda x: float(np.linalg.norm(np.asarray(x["centre"][:2]) - centre)))
        best["state"] = "converged"
        best["b_cylinder"] = cyl
        ids.append(int(best["id"]))
    (run / "targets.json").write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n")
    return ids


#: Settings that make a reconstruction of the tiny survey take seconds, not a minute.
FAST_RECONSTRUCTION = ("--set", "reconstruction.refine_poses=false", "--set", "reconstruction.voxel_size=0.04",
                       "--set", "reconstruction.compact_voxel=0.1")


# --- the simulated logs -----------------------------------------------------------------------
# test_sim_survey's TINY scenario (a 167 s survey over one PBR and one
# distractor, 160x120 camera): about 3 MB per log, 10 s to simulate.


@dataclass(frozen=True)
class SimLog:
    """One simulated log: its path (a .bag file or a ROS 2 bag folder), format and truth file."""

    path: Path
    fmt: str
    truth: Path


_CACHE: dict[tuple[str, str], SimLog] = {}


def sim_log(root: Path, fmt: str) -> SimLog:
    """The TINY survey as ``fmt`` ("ros1" or "ros2-mcap") under ``root``, simulated once per process."""
    from test_sim_survey import TINY

    from pbrcli.config import Config
    from pbrcli.sim.scenario import parse_scenario
    from pbrcli.sim.survey import simulate

    key = (str(root), fmt)
    if key not in _CACHE:
        folder = root / fmt
        if folder.exists():
            shutil.rmtree(folder)
        folder.mkdir(parents=True)
        (folder / "tiny.toml").write_text(TINY)
        sc = parse_scenario(TINY, folder / "tiny.toml")
        log = folder / ("tiny.bag" if fmt == "ros1" else "tiny")
        res = simulate(sc, Config(), log, fmt=fmt)
        _CACHE[key] = SimLog(res.log, fmt, res.truth)
    return _CACHE[key]


def run_and_signal(args: Sequence[str], delay_s: float, sig: int, timeout: float = 120.0,
                   env: dict[str, str] | None = None, group: bool = True) -> tuple[int | None, str, str, bool]:
    """Start ``pbrmap ARGS``, send ``sig`` to its process group after ``delay_s`` seconds.

    The group, as a terminal's Ctrl-C does: worker processes get the signal
    too (``group=False``: the pbrmap process alone, as ``kill -INT PID``
    does). Returns (exit status or None on a hang, stdout, stderr, whether the
    signal was sent before the command ended by itself).
    """
    full_env = dict(os.environ, **(env or {}))
    full_env.setdefault("PYTHONHASHSEED", "0")
    # A shell starts background jobs with SIGINT ignored, and Python then installs no handler:
    # the command would rightly ignore the Ctrl-C. Give it the default, as a terminal would.
    proc = subprocess.Popen([*PBRMAP, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=full_env, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    sent = False
    try:
        proc.wait(timeout=delay_s)
    except subprocess.TimeoutExpired:
        if group:
            os.killpg(proc.pid, sig)
        else:
            os.kill(proc.pid, sig)
        sent = True
    try:
        out, err = proc.communicate(timeout=timeout)
        code: int | None = proc.returncode
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        code = None
    if sig == signal.SIGKILL or not group:
        # orphaned workers of a killed parent must not outlive the test
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    return code, out, err, sent


@dataclass(frozen=True)
class Signalled:
    """One signalled run: exit status (None on a hang), output, whether the signal came first, when."""

    code: int | None
    out: str
    err: str
    sent: bool
    delay: float
    started: float


def signal_in_time(args: Sequence[str], took: float, shares: Sequence[float], sig: int,
                   landed: Callable[[Signalled], bool], reset: Callable[[], None] | None = None,
                   min_delay: float = 0.0, group: bool = True, timeout: float = 120.0) -> Signalled:
    """Signal ``pbrmap ARGS`` at ``share * took`` seconds, each share in turn, until one lands in the work.

    ``took`` is the machine's own uninterrupted run time. On a loaded
    machine a run can be faster than that was, and a signal then arrives
    after the work (the command finished first): it is tried again earlier,
    after ``reset()`` has put the inputs back. ``landed`` judges a try (and
    may assert on it); the last try is returned, landed or not.
    """
    res = Signalled(None, "", "", False, 0.0, 0.0)
    for share in shares:
        if reset is not None:
            reset()
        delay = max(share * took, min_delay)
        started = time.time()
        code, out, err, sent = run_and_signal(args, delay, sig, timeout=timeout, group=group)
        res = Signalled(code, out, err, sent, delay, started)
        if landed(res):
            break
    return res


@contextlib.contextmanager
def tmpfs(folder: Path, size: str) -> Any:
    """Mount a tmpfs of ``size`` (e.g. "200k") on ``folder`` for the block; skip the test when not permitted."""
    import pytest

    folder.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root (run the disk tests as root, e.g. in the CI container)")
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)],
                         capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"mount -t tmpfs is not permitted here: {res.stderr.strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], capture_output=True)


def remount(folder: Path, options: str) -> None:
    """``mount -o remount,OPTIONS`` a tmpfs mounted by :func:`tmpfs` (e.g. "ro", "size=2m")."""
    subprocess.run(["mount", "-o", f"remount,{options}", str(folder)], check=True, capture_output=True)
