"""One reader for every flight log pbrmap takes: :func:`open_log`.

Formats (see docs/logs.md):

- ROS 1 ``.bag``; several given together are merged in log time order;
- ROS 2 bag folders (``metadata.yaml``) in sqlite3 or MCAP storage, split
  over several files; a bare ``.db3`` file without its metadata;
- a bare ``.mcap`` file: ROS 2 profile through rosbags, anything else
  (e.g. JSON-encoded channels) through the ``mcap`` library.

Messages stream in log-time order (the time the recorder received them,
float seconds) and are deserialized only when :meth:`LogMessage.decode` is
called. Every failure to open or read a log is a
:class:`~pbrcli.errors.LogError` naming the file and the problem on one line.
"""

from __future__ import annotations

import struct
import warnings
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

from pbrcli.errors import LogError, PbrmapError
from pbrcli.io.logs_base import Backend, LogMessage, LogWarning, TopicInfo, log_error, one_line

__all__ = ["LogMessage", "LogReader", "LogWarning", "TopicInfo", "open_log", "sniff_format"]

_ROS1_MAGIC = b"#ROSBAG V2.0\n"
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_SQLITE_MAGIC = b"SQLite format 3\x00"


def sniff_format(path: Path) -> str:
    """The kind of one path: "ros1", "ros2-dir", "sqlite3", "mcap", from its magic bytes (or folder).

    Raises :class:`LogError` for a missing path, an empty file or unknown content.
    """
    if not path.exists():
        raise LogError("no such file or folder", path)
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "ros2-dir"
        inside = sorted(p.name for p in path.iterdir() if p.suffix in (".bag", ".db3", ".mcap"))
        hint = f"; give the file(s) inside instead ({', '.join(inside[:3])})" if inside else ""
        raise LogError(f"a folder without metadata.yaml is not a ROS 2 bag{hint}", path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise LogError(f"cannot read: {exc.strerror}", path) from None
    if not head:
        raise LogError("the file is empty (0 bytes)", path)
    if head.startswith(_ROS1_MAGIC[:12]):
        return "ros1"
    if head.startswith(_MCAP_MAGIC):
        return "mcap"
    if head.startswith(_SQLITE_MAGIC):
        return "sqlite3"
    if head.startswith(b"#ROSBAG"):
        raise LogError("unsupported ROS bag version (pbrmap reads bag format 2.0)", path)
    raise LogError("not a ROS bag, ROS 2 bag or MCAP file (unrecognised content)", path)


def _library_errors() -> tuple[type[BaseException], ...]:
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    errs: list[type[BaseException]] = [AnyReaderError, Reader1Error, Reader2Error, SerdeError, TypesysError,
                                       struct.error, ValueError, KeyError, IndexError, TypeError, EOFError,
                                       OSError, AssertionError, UnicodeDecodeError, RuntimeError]
    try:
        from mcap.exceptions import McapError

        errs.append(McapError)
    except ImportError:  # pragma: no cover
        pass
    try:
        import sqlite3

        errs.append(sqlite3.Error)
    except ImportError:  # pragma: no cover
        pass
    return tuple(errs)


def _file_size(path: Path) -> int:
    if path.is_dir():
        return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
    return path.stat().st_size


class LogReader:
    """An open flight log (use :func:`open_log`). A context manager; :meth:`close` releases files.

    Attributes
    ----------
    paths : the log's paths as given (a ROS 2 bag is its folder).
    storage : "ros1", "ros2-sqlite3", "ros2-mcap" or "mcap".
    size_bytes : total size of the log's files (bytes).
    start, end : log time of the first and last message (s; 0 for an empty log).
    message_count : messages in the log (from its index).
    topics : topic name -> :class:`TopicInfo`, sorted by name.
    warnings : problems found that did not stop reading (also issued as :class:`LogWarning`).
    """

    def __init__(self, paths: Sequence[Path], backend: Backend) -> None:
        self.paths = list(paths)
        self._backend: Backend | None = backend
        self.storage = backend.storage
        self.size_bytes = sum(_file_size(p) for p in self.paths)
        self.start = backend.start_ns / 1e9
        self.end = backend.end_ns / 1e9
        self.message_count = sum(backend.topic_counts.values())
        self.warnings: list[str] = []
        for text in backend.warnings:
            self._warn(text)
        if backend.index_count != self.message_count:
            self._warn(f"the index says {backend.index_count} messages but the data files hold {self.message_count}")
        duration = self.duration
        self.topics: dict[str, TopicInfo] = {}
        for name in sorted(backend.topic_types):
            msgtype = backend.topic_types[name]
            count = backend.topic_counts.get(name, 0)
            self.topics[name] = TopicInfo(
                name=name, msgtype=msgtype, count=count,
                rate_hz=count / duration if duration > 0 else 0.0,
                definition_available=backend.has_definition(name, msgtype),
                serialization=backend.topic_formats.get(name, ""))

    @property
    def duration(self) -> float:
        """``end - start`` (s)."""
        return max(0.0, self.end - self.start)

    @property
    def path(self) -> Path:
        """The first path (the one error messages name)."""
        return self.paths[0]

    def _warn(self, text: str) -> None:
        self.warnings.append(text)
        warnings.warn(f"{self.path}: {text}", LogWarning, stacklevel=3)

    def _live(self) -> Backend:
        if self._backend is None:
            raise LogError("the log is closed", self.path)
        return self._backend

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[LogMessage]:
        """Stream the messages of ``topics`` (all when None) in log time order.

        A topic that is not in the log raises :class:`LogError`. A read that
        fails, or ends with fewer messages than the index lists, raises
        :class:`LogError` when it yielded none (never a silent empty result);
        otherwise it ends there with a :class:`LogWarning` saying how much was
        read, so that callers keep the messages before the damage.
        """
        backend = self._live()
        wanted = None if topics is None else set(topics)
        if wanted is not None and (unknown := sorted(wanted - set(self.topics))):
            raise LogError(f"no topic {unknown[0]} in this log", self.path)
        expected = sum(t.count for n, t in self.topics.items() if wanted is None or n in wanted)
        types = {n: t.msgtype for n, t in self.topics.items()}
        decoder = backend.decode
        yielded = 0
        last_ns = backend.start_ns
        errors = _library_errors()
        try:
            for t_ns, topic, raw in backend.records(wanted):
                yielded += 1
                last_ns = t_ns
                yield LogMessage(topic, types.get(topic, ""), t_ns / 1e9, raw, decoder)
        except PbrmapError:
            raise
        except errors as exc:
            if yielded == 0:
                raise log_error(f"read failed before any message (truncated or corrupt?): {one_line(exc)}",
                                self.path) from None
            # A survey cannot be flown again: keep what was read, say what is lost.
            self._warn(f"reading stopped after {yielded} of {expected} messages, "
                       f"{(last_ns - backend.start_ns) / 1e9:.1f} s into the log (truncated or corrupt?): "
                       f"{one_line(exc)}; the rest is lost")
            return
        if yielded < expected:
            if yielded == 0:
                raise LogError(f"its index lists {expected} messages but none could be read", self.path)
            self._warn(f"read {yielded} of the {expected} messages its index lists")

    def close(self) -> None:
        """Release the log's files (idempotent)."""
        if self._backend is not None:
            self._backend.close()
            self._backend = None

    def __enter__(self) -> LogReader:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


def _as_paths(path_or_paths: str | Path | Sequence[str | Path]) -> list[Path]:
    if isinstance(path_or_paths, (str, Path)):
        paths = [Path(path_or_paths)]
    else:
        paths = [Path(p) for p in path_or_paths]
    if not paths:
        raise LogError("no log given")
    # A ROS 2 bag named by its metadata.yaml means the bag folder.
    return [p.parent if p.name == "metadata.yaml" and p.is_file() else p for p in paths]


def open_log(path_or_paths: str | Path | Sequence[str | Path]) -> LogReader:
    """Open a flight log (one path, or several ROS 1 bags to merge); see the module notes.

    Raises :class:`LogError` naming the file for a missing path, unknown or
    corrupt content, unsupported serialization, or a mix of formats.
    """
    paths = _as_paths(path_or_paths)
    kinds = [sniff_format(p) for p in paths]
    if len(paths) > 1 and any(k != "ros1" for k in kinds):
        bad = next(p for p, k in zip(paths, kinds, strict=True) if k != "ros1")
        raise LogError("only ROS 1 bags can be merged; give a ROS 2 bag or an MCAP file on its own", bad)
    errors = _library_errors()
    backend: Any
    try:
        if kinds[0] == "ros1":
            from pbrcli.io.logs_rosbags import RosbagsBackend

            backend = RosbagsBackend(paths, ros1=True)
        elif kinds[0] in ("ros2-dir", "sqlite3"):
            from pbrcli.io.logs_rosbags import RosbagsBackend

            path = paths[0]
            if kinds[0] == "sqlite3" and path.suffix != ".db3":
                raise LogError("an SQLite file that is not named .db3 is not read as a ROS 2 bag", path)
            backend = RosbagsBackend(paths, ros1=False)
        else:
            backend = _open_mcap(paths[0])
    except PbrmapError:
        raise
    except errors as exc:
        # A recorder that died leaves no index (ROS 1) or no summary (MCAP): read what is there.
        from pbrcli.io.logs_salvage import open_salvaged

        backend = open_salvaged(paths, kinds[0], one_line(exc))
        if backend is None:
            if isinstance(exc, FileNotFoundError):
                raise log_error(f"a file of the log is missing: {one_line(exc)}", paths[0]) from None
            raise log_error(f"cannot read ({_kind_name(kinds[0])}): {one_line(exc)}", paths[0]) from None
    reader = LogReader(paths, backend)
    return reader


def _kind_name(kind: str) -> str:
    return {"ros1": "ROS 1 bag", "ros2-dir": "ROS 2 bag", "sqlite3": "ROS 2 sqlite3 file",
            "mcap": "MCAP file"}.get(kind, kind)


def _open_mcap(path: Path) -> Any:
    """A ROS 2 profile MCAP through rosbags; other MCAP through the mcap library."""
    from rosbags.rosbag2 import ReaderError

    from pbrcli.io.logs_mcap import McapBackend
    from pbrcli.io.logs_rosbags import RosbagsBackend

    if path.suffix != ".mcap":
        return McapBackend(path)
    try:
        return RosbagsBackend([path], ros1=False)
    except ReaderError as exc:
        if "profile" not in str(exc).lower():
            raise
    return McapBackend(path)
