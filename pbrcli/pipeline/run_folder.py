"""Writing and reading the RUN folder (docs/run-folder.md is the contract).

:class:`RunWriter` is what ``pbrmap replay`` writes through: every file goes
through :mod:`pbrcli.io.atomic`, and the two streams that grow with the log
(``events.jsonl`` and ``poses.npy``) are written as they come, to temporary
files renamed at the end, so replay memory does not grow with the log.
:func:`load_run` is what later commands read through; it refuses a RUN
written with another layout version.
"""

from __future__ import annotations

import contextlib
import heapq
import json
import math
import shutil
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from pbrcli import RUN_FORMAT_VERSION
from pbrcli.config import Config, config_to_toml, load_config
from pbrcli.errors import ConfigError, OutputError, RunFolderError
from pbrcli.io.atomic import atomic_open, is_temporary, temporary_path, write_json, write_text

#: Events are held this long (s of log time) so that those stamped slightly out
#: of order (detections are logged late) are still written sorted by ``t``.
EVENT_REORDER_WINDOW_S = 30.0

POSE_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars/arrays as plain numbers/lists and non-finite floats as None."""
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return value


def _json_default(value: Any) -> Any:
    """numpy values for json.dumps (non-finite floats are caught by allow_nan=False)."""
    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    raise TypeError(f"cannot write {type(value).__name__} as JSON")


class EventLog:
    """``events.jsonl`` as a stream: events sorted by ``t``, ties in the order they came.

    An event is a dict with ``t`` (s, log time) and ``kind``. Events wait in a
    heap for :data:`EVENT_REORDER_WINDOW_S` of log time, then are written.
    An event older than one already written is written anyway and counted in
    :attr:`out_of_order` (the file then is sorted only within the window).
    """

    def __init__(self, fh: IO[str], window_s: float = EVENT_REORDER_WINDOW_S) -> None:
        self._fh = fh
        self._window = window_s
        self._heap: list[tuple[float, int, str]] = []
        self._seq = 0
        self._latest = -math.inf
        self._written_t = -math.inf
        self.count = 0
        self.out_of_order = 0

    def add(self, event: Mapping[str, Any]) -> None:
        """Queue one event (its ``t`` must be a finite number)."""
        t = float(event["t"])
        try:
            line = json.dumps(event, sort_keys=True, allow_nan=False, default=_json_default)
        except ValueError:  # a NaN or infinity somewhere: the slow path writes it as null
            line = json.dumps(jsonable(event), sort_keys=True, allow_nan=False)
        heapq.heappush(self._heap, (t, self._seq, line))
        self._seq += 1
        self.count += 1
        self._latest = max(self._latest, t)
        while self._heap and self._heap[0][0] < self._latest - self._window:
            self._write(heapq.heappop(self._heap))

    def _write(self, item: tuple[float, int, str]) -> None:
        if item[0] < self._written_t:
            self.out_of_order += 1
        self._written_t = max(self._written_t, item[0])
        self._fh.write(item[2] + "\n")

    def close(self) -> None:
        """Write every queued event."""
        while self._heap:
            self._write(heapq.heappop(self._heap))


class PoseLog:
    """``poses.npy`` as a stream: rows (t, x, y, z, qx, qy, qz, qw) float64 appended to a raw file.

    :meth:`finish` writes the ``.npy`` header and copies the rows after it.
    """

    def __init__(self, raw_path: Path) -> None:
        self._path = raw_path
        self._fh: IO[bytes] = open(raw_path, "wb")  # noqa: SIM115 - closed in finish()
        self.count = 0

    def add(self, t: float, position: NDArray[np.float64], q_xyzw: NDArray[np.float64]) -> None:
        """Append one pose (s, m, quaternion x, y, z, w)."""
        row = np.empty(8, dtype="<f8")
        row[0] = t
        row[1:4] = position
        row[4:8] = q_xyzw
        self._fh.write(row.tobytes())
        self.count += 1

    def finish(self, final: Path) -> None:
        """Write the collected rows as an (N, 8) float64 ``.npy`` file, atomically."""
        self._fh.close()
        header = {"descr": "<f8", "fortran_order": False, "shape": (self.count, 8)}
        with atomic_open(final, "wb") as out:
            np.lib.format.write_array_header_1_0(out, header)
            with open(self._path, "rb") as raw:
                shutil.copyfileobj(raw, out, 1 << 20)
        self._path.unlink(missing_ok=True)

    def abort(self) -> None:
        """Drop the raw file (the replay failed)."""
        with contextlib.suppress(OSError):
            self._fh.close()
        self._path.unlink(missing_ok=True)


#: What a RUN folder holds (docs/run-folder.md): a folder of only these, and of
#: pbrmap's temporary files, is a RUN (maybe an interrupted one) that a new replay may replace.
RUN_ENTRIES = frozenset({"run.json", "config.toml", "targets.json", "events.jsonl", "poses.npy",
                         "recording.rrd", "points", "plans", "reconstructions", "report", "evaluation"})
#: Entries a new replay removes: everything that belongs to the earlier run's targets.
_STALE = ("points", "plans", "reconstructions", "report", "evaluation")


def prepare_run_folder(folder: str | Path) -> Path:
    """Make ``folder`` ready for a new replay and return it.

    It may not exist, be empty, or be an earlier RUN, complete or interrupted
    (it holds only :data:`RUN_ENTRIES` and pbrmap's temporary files): then the
    earlier run's ``run.json``, leftover temporary files, ``points/``,
    ``plans/``, ``reconstructions/``, ``report/`` and ``evaluation/`` are
    removed, since a new replay renumbers the targets and no stale result may
    survive. Any other non-empty folder is refused (nothing is deleted).
    """
    path = Path(folder)
    if path.exists() and not path.is_dir():
        raise OutputError("exists and is not a folder", path)
    if path.is_dir():
        names = [p.name for p in path.iterdir()]
        foreign = sorted(n for n in names if n not in RUN_ENTRIES and not is_temporary(n))
        if foreign:
            raise OutputError(f"folder is not empty and is not a RUN folder (it holds {foreign[0]!r}); "
                              "choose another -o", path)
        # Only RUN names is not enough: a folder of the user's holding just a report/ or points/
        # would be emptied. A RUN has run.json; an interrupted replay has left its config.toml
        # (written first) or pbrmap's temporary files.
        if names and not ({"run.json", "config.toml"} & set(names) or any(is_temporary(n) for n in names)):
            raise OutputError(f"folder is not empty and is not a RUN folder (it holds {sorted(names)[0]!r} "
                              "but no run.json or config.toml); choose another -o", path)
        try:
            (path / "run.json").unlink(missing_ok=True)  # first: an interrupted replay must not look complete
            for name in names:
                if is_temporary(name):
                    (path / name).unlink(missing_ok=True)
            for sub in _STALE:
                if (path / sub).is_dir():
                    shutil.rmtree(path / sub)
        except OSError as exc:
            raise OutputError(f"cannot replace the earlier RUN ({exc.strerror})", path) from exc
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create the RUN folder ({exc.strerror})", path) from exc
    return path


def write_targets_json(path: Path, targets: Sequence[Mapping[str, Any]]) -> None:
    """targets.json, atomically: byte for byte ``write_json(path, {"format_version": V, "targets": jsonable(targets)})``.

    Encoded one target at a time (each target's indented JSON shifted right
    by the 4 spaces of its nesting), so that neither a JSON-ready copy of
    every record nor the whole document's text is held at once: with a
    record per observation, they grew with the log's length.
    """
    if not targets:
        write_json(path, {"format_version": RUN_FORMAT_VERSION, "targets": []})
        return
    with atomic_open(path) as fh:
        fh.write(f'{{\n  "format_version": {json.dumps(RUN_FORMAT_VERSION)},\n  "targets": [\n')
        last = len(targets) - 1
        for k, record in enumerate(targets):
            text = json.dumps(jsonable(record), indent=2, sort_keys=True, allow_nan=False)
            fh.write("    " + text.replace("\n", "\n    "))  # JSON text has no raw newline inside a value
            fh.write(",\n" if k < last else "\n")
        fh.write("  ]\n}\n")


class RunWriter:
    """Writes one RUN folder; use as a context manager around a replay.

    Streams: :attr:`events` (:class:`EventLog`) and :attr:`poses`
    (:class:`PoseLog`). At the end call :meth:`finish` with run.json's
    content and the target records; ``run.json`` is written last, so a
    folder with ``run.json`` is a complete RUN. Leaving the context with an
    exception removes the temporary files.
    """

    def __init__(self, folder: str | Path) -> None:
        self.path = prepare_run_folder(folder)
        self._stack = contextlib.ExitStack()
        fh = self._stack.enter_context(atomic_open(self.path / "events.jsonl"))
        self.events = EventLog(fh)
        self.poses = PoseLog(temporary_path(self.path / "poses.npy"))
        self._finished = False

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is not None:
            self.poses.abort()
            self._stack.__exit__(exc_type, exc, tb)

    def write_config(self, cfg: Config) -> None:
        """config.toml: the effective configuration, with comments."""
        write_text(self.path / "config.toml", config_to_toml(cfg))

    def write_points(self, target_id: int, points: NDArray[np.floating[Any]]) -> str:
        """points/<id>.npy, (m, 3) float32; returns its path relative to the RUN."""
        rel = f"points/{int(target_id)}.npy"
        arr = np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        with atomic_open(self.path / rel, "wb") as fh:
            np.save(fh, arr, allow_pickle=False)
        return rel

    def write_plan(self, target_id: int, name: str, content: Mapping[str, Any]) -> str:
        """plans/<id>/<name>.json; returns its path relative to the RUN."""
        rel = f"plans/{int(target_id)}/{name}.json"
        write_json(self.path / rel, jsonable(content))
        return rel

    def finish(self, run_info: Mapping[str, Any], targets: Sequence[Mapping[str, Any]]) -> None:
        """Close the streams and write targets.json, then run.json."""
        self.events.close()
        self.poses.finish(self.path / "poses.npy")
        self._stack.close()  # renames events.jsonl; the raw pose file is already gone
        write_targets_json(self.path / "targets.json", targets)
        info = dict(jsonable(run_info))
        info["format_version"] = RUN_FORMAT_VERSION
        write_json(self.path / "run.json", info)
        self._finished = True


class RunFolder:
    """A RUN folder opened for reading (see :func:`load_run`).

    Attributes
    ----------
    path : Path
    info : dict
        run.json (log, roles, camera, T_b_c, ground_z, summary...).
    targets : list of dict
        targets.json's ``targets``, each as documented in docs/run-folder.md.
    """

    def __init__(self, path: Path, info: dict[str, Any], targets: list[dict[str, Any]]) -> None:
        self.path = path
        self.info = info
        self.targets = targets

    @property
    def log_paths(self) -> list[Path]:
        """The replayed log's files."""
        return [Path(p) for p in self.info.get("log", {}).get("paths", [])]

    def target(self, target_id: int) -> dict[str, Any]:
        """One target's record by id (RunFolderError when absent)."""
        for t in self.targets:
            if int(t["id"]) == int(target_id):
                return t
        raise RunFolderError(f"no target {target_id} in targets.json", self.path)

    def events(self) -> Iterator[dict[str, Any]]:
        """events.jsonl, one dict per line, lazily."""
        p = self.path / "events.jsonl"
        try:
            with open(p, encoding="utf-8") as fh:
                for n, line in enumerate(fh, 1):
                    if line.strip():
                        try:
                            yield json.loads(line)
                        except json.JSONDecodeError:
                            raise RunFolderError(f"line {n} is not JSON (damaged file)", p) from None
        except FileNotFoundError:
            raise RunFolderError("missing (the RUN folder is incomplete)", p) from None
        except UnicodeDecodeError:
            raise RunFolderError("not UTF-8 text (damaged file)", p) from None

    def poses(self) -> NDArray[np.float64]:
        """poses.npy: (N, 8) float64 rows t, x, y, z, qx, qy, qz, qw."""
        arr = _load_npy(self.path / "poses.npy")
        if arr.ndim != 2 or arr.shape[1] != 8:
            raise RunFolderError(f"expected an (N, 8) array, got shape {arr.shape}", self.path / "poses.npy")
        return np.asarray(arr, dtype=np.float64)

    def points(self, target_id: int) -> NDArray[np.float32]:
        """A target's final points, (m, 3) float32 (m)."""
        rel = self.target(target_id).get("points_file") or f"points/{int(target_id)}.npy"
        arr = _load_npy(self.path / rel)
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise RunFolderError(f"expected an (m, 3) array, got shape {arr.shape}", self.path / rel)
        return np.asarray(arr, dtype=np.float32)

    def config(self) -> Config:
        """The effective configuration the RUN was made with (config.toml)."""
        p = self.path / "config.toml"
        if not p.is_file():
            raise RunFolderError("missing (the RUN folder is incomplete)", p)
        try:
            return load_config(p)
        except ConfigError as exc:
            raise RunFolderError(f"configuration is not valid for this pbrmap: {exc.message}", p) from None


def _load_npy(p: Path) -> NDArray[Any]:
    try:
        return np.asarray(np.load(p, allow_pickle=False))
    except FileNotFoundError:
        raise RunFolderError("missing (the RUN folder is incomplete)", p) from None
    except (ValueError, OSError, EOFError) as exc:
        raise RunFolderError(f"not a readable .npy file ({exc})", p) from None


def _load_json(p: Path, what: str) -> dict[str, Any]:
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise RunFolderError(f"missing: {what}", p) from None
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise RunFolderError("not valid JSON (damaged file)", p) from None
    if not isinstance(data, dict):
        raise RunFolderError("expected a JSON object", p)
    return data


def _check_version(data: Mapping[str, Any], p: Path) -> None:
    v = data.get("format_version")
    if v != RUN_FORMAT_VERSION:
        raise RunFolderError(
            f"RUN folder format_version {v!r}, but this pbrmap reads format_version "
            f"{RUN_FORMAT_VERSION}: replay the log again with this pbrmap", p)


def load_run(path: str | Path) -> RunFolder:
    """Open a RUN folder written by ``pbrmap replay``.

    Raises :class:`~pbrcli.errors.RunFolderError` when the folder, run.json
    or targets.json is missing or damaged, or when it was written with
    another RUN layout version (the message gives both versions).
    """
    folder = Path(path)
    if not folder.is_dir():
        raise RunFolderError("not a folder (expected a RUN folder made by pbrmap replay)", folder)
    info = _load_json(folder / "run.json", "not a complete RUN folder (pbrmap replay writes run.json last)")
    _check_version(info, folder / "run.json")
    tdata = _load_json(folder / "targets.json", "the RUN folder is incomplete")
    _check_version(tdata, folder / "targets.json")
    targets = tdata.get("targets")
    if not isinstance(targets, list):
        raise RunFolderError("'targets' is not a list", folder / "targets.json")
    return RunFolder(folder, info, targets)
