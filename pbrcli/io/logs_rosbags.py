"""Reading ROS 1 bags and ROS 2 bags (sqlite3, MCAP; folders or bare files) with rosbags.

rosbags' readers do the parsing; this module adds what pbrmap needs on top:

- several ROS 1 bags, and the files of a split ROS 2 bag, merged in log time
  order (rosbags reads a split bag file after file);
- every storage file's own connections are read, so that metadata whose QoS
  text differs from the data file's (rosbag2's own ``talker`` test bag) does
  not silently filter every message out;
- a type store per log (:mod:`pbrcli.io.typestore`): stored definitions, then
  shipped ones, then the built-in store, so that a bag without definitions
  still decodes standard and shipped types;
- vision_msgs with no stored definition: the layout is guessed from the
  distribution and, if the bytes do not fit, the other layouts are tried.
"""

from __future__ import annotations

import heapq
import os
import struct
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinitionFormat
from rosbags.rosbag1 import Reader as Reader1
from rosbags.rosbag2 import Reader as Reader2
from rosbags.serde import SerdeError
from rosbags.typesys import TypesysError

from pbrcli.errors import BadMessage
from pbrcli.io.logs_base import LogWarning, log_error, one_line
from pbrcli.io.typestore import VISION_LAYOUTS, Typesdict, build_typestore, parse_definition

try:  # the same zstd module rosbags itself uses for per-message compression
    from compression import zstd  # type: ignore[import-not-found,unused-ignore]
except ImportError:  # pragma: no cover - Python < 3.14
    from backports import zstd  # type: ignore[import-not-found,no-redef,unused-ignore]

_RUNTIME_ERRORS = (ValueError, KeyError, IndexError, TypeError, EOFError, OSError, AssertionError)


def _embedded_types(connections: list[Connection], warn: list[str]) -> Typesdict:
    """Definitions stored with the connections; a malformed one is skipped with a warning."""
    typs: Typesdict = {}
    seen: set[str] = set()
    for conn in connections:
        fmt = conn.msgdef.format
        if conn.msgtype in seen or fmt == MessageDefinitionFormat.NONE:
            continue
        seen.add(conn.msgtype)
        if not conn.msgdef.data.strip():
            warn.append(f"topic {conn.topic}: empty message definition for {conn.msgtype}")
            continue
        try:
            typs.update(parse_definition(
                conn.msgtype, "idl" if fmt == MessageDefinitionFormat.IDL else "msg", conn.msgdef.data))
        except (TypesysError, *_RUNTIME_ERRORS) as exc:
            warn.append(f"topic {conn.topic}: unreadable message definition for {conn.msgtype}: {one_line(exc)}")
    return typs


class RosbagsBackend:
    """ROS 1 bags (one or several, merged) or one ROS 2 bag (folder, bare .db3 or .mcap)."""

    def __init__(self, paths: list[Path], ros1: bool) -> None:
        self.paths = paths
        self.ros1 = ros1
        self.warnings: list[str] = []
        self._readers: list[Any] = []
        try:
            self._open()
        except BaseException:
            self.close()
            raise

    def _open(self) -> None:
        where = self.paths[0] if len(self.paths) == 1 else ", ".join(map(str, self.paths))
        distro: str | None = None
        # Each "storage" is one file whose messages(connections) we call directly.
        storages: list[tuple[Any, list[Connection]]] = []
        self._message_compressed = False
        index_count = 0
        for path in self.paths:
            reader: Any = Reader1(path) if self.ros1 else Reader2(path)
            self._readers.append(reader)
            reader.open()
            index_count += reader.message_count
            if self.ros1:
                storages.append((reader, list(reader.connections)))
                continue
            distro = reader.ros_distro
            self._message_compressed = reader.compression_mode == "message"
            inner = reader.storage
            for storage in getattr(inner, "storages", None) or [inner]:
                storages.append((storage, list(storage.connections)))
        self.index_count = index_count
        self._storages = storages
        conns = [c for _, cs in storages for c in cs]
        formats: dict[str, str] = {}
        for c in conns:
            fmt = "ros1" if self.ros1 else c.ext.serialization_format if isinstance(c.ext, ConnectionExtRosbag2) else "cdr"
            formats[c.topic] = fmt
        bad = sorted({f for f in formats.values() if f not in ("ros1", "cdr")})
        if bad:
            raise log_error(f"unsupported serialization format {bad[0]!r} (pbrmap reads CDR and ROS 1)", where)
        self.storage = "ros1" if self.ros1 else self._storage_name()
        self.topic_formats = formats
        self.topic_types: dict[str, str] = {}
        self.topic_counts: dict[str, int] = {}
        for c in conns:
            self.topic_types.setdefault(c.topic, c.msgtype)
            self.topic_counts[c.topic] = self.topic_counts.get(c.topic, 0) + c.msgcount
        self.start_ns = min((r.start_time for r in self._readers), default=0)
        self.end_ns = max((r.end_time for r in self._readers), default=0)
        if self.index_count == 0 or self.start_ns > self.end_ns:
            self.start_ns = self.end_ns = 0
        else:
            self.end_ns -= 1  # rosbags reports one nanosecond past the last message
        embedded = _embedded_types(conns, self.warnings)
        # A definition stored in a ROS 2 metadata.yaml connection is already in conns.
        for r in self._readers:
            if not self.ros1:
                embedded.update(_embedded_types(list(r.connections), self.warnings))
        self._defined = set(embedded)
        self._distro = distro
        try:
            self.typestore = build_typestore(ros1=self.ros1, distro=distro, embedded=embedded)
        except (TypesysError, *_RUNTIME_ERRORS) as exc:
            self.warnings.append(f"stored message definitions conflict ({one_line(exc)}); using shipped ones")
            self.typestore = build_typestore(ros1=self.ros1, distro=distro)
        self._alt_stores: dict[str, Any] = {}  # topic -> typestore that decoded it (vision_msgs guess)

    def _storage_name(self) -> str:
        p = self.paths[0]
        if p.is_dir():
            files = [f for f in p.iterdir() if f.suffix in (".mcap", ".db3")]
            return "ros2-mcap" if any(f.suffix == ".mcap" for f in files) else "ros2-sqlite3"
        return "mcap" if p.suffix == ".mcap" else "ros2-sqlite3"  # a bare file: no ROS 2 folder

    def has_definition(self, topic: str, msgtype: str) -> bool:
        """Whether the log's type store can deserialize ``msgtype``."""
        return msgtype in self.typestore.fielddefs

    def records(self, topics: set[str] | None) -> Iterator[tuple[int, str, bytes | memoryview]]:
        """Every message ``(log_time_ns, topic, raw)`` of the chosen topics, merged in log time order."""
        gens = []
        for storage, conns in self._storages:
            chosen = [c for c in conns if topics is None or c.topic in topics]
            if chosen:
                gens.append(self._storage_records(storage, chosen))
        yield from heapq.merge(*gens, key=lambda rec: rec[0])

    def _storage_records(self, storage: Any, conns: list[Connection]) -> Iterator[tuple[int, str, bytes | memoryview]]:
        if self.ros1 and _uncompressed_ros1(storage):
            yield from _ros1_direct(storage, conns)
            return
        if not self._message_compressed and getattr(storage, "chunks", None) and hasattr(storage, "statistics"):
            yield from _mcap_direct(storage, conns)
            return
        decompress = zstd.decompress if self._message_compressed else None
        for conn, t_ns, raw in storage.messages(conns, None, None):
            yield t_ns, conn.topic, (decompress(raw) if decompress else raw)

    def decode(self, topic: str, msgtype: str, raw: bytes | memoryview) -> Any:
        """Deserialize with the log's store (ROS 1 or CDR).

        When the bytes do not fit the definition used, other definitions of the
        same type are tried once per topic, and the one that fits is kept (with a
        :class:`LogWarning`): for a stored definition, the standard one (some test
        bags store stub definitions); for vision_msgs without a stored
        definition, the other released layouts.
        """
        store = self._alt_stores.get(topic, self.typestore)
        if msgtype not in store.fielddefs:
            raise log_error(f"topic {topic}: message type {msgtype} has no definition in the log or in pbrmap",
                            self.paths[0])
        try:
            return self._deserialize(store, raw, msgtype)
        except (SerdeError, *_RUNTIME_ERRORS) as exc:
            if topic not in self._alt_stores:
                for what, alt in self._alternatives(msgtype):
                    try:
                        msg = self._deserialize(alt, raw, msgtype)
                    except (SerdeError, *_RUNTIME_ERRORS):
                        continue
                    self._alt_stores[topic] = alt
                    warnings.warn(f"{self.paths[0]}: topic {topic}: the bytes do not fit the definition of "
                                  f"{msgtype} in use; decoded with {what}", LogWarning, stacklevel=3)
                    return msg
            raise BadMessage(f"topic {topic}: cannot deserialize {msgtype}: {one_line(exc)}") from None

    def _alternatives(self, msgtype: str) -> Iterator[tuple[str, Any]]:
        """Other type stores that define ``msgtype`` differently, most likely first."""
        if msgtype in self._defined:
            std = build_typestore(ros1=self.ros1, distro=self._distro)
            if msgtype in std.fielddefs and std.fielddefs[msgtype] != self.typestore.fielddefs[msgtype]:
                yield "the standard definition (the stored one does not match)", std
        elif msgtype.startswith("vision_msgs/"):
            # ROS 1 bags always store definitions, so only the ROS 2 layouts are candidates.
            for layout in [x for x in VISION_LAYOUTS if x != "noetic" or self.ros1]:
                yield f"the {layout} layout", build_typestore(ros1=self.ros1, distro=self._distro,
                                                               vision_layout=layout)

    def _deserialize(self, store: Any, raw: bytes | memoryview, msgtype: str) -> Any:
        # A memoryview keeps rosbags from copying the payload (it slices off the CDR
        # header), so image arrays are views of the message bytes (read-only).
        view = raw if isinstance(raw, memoryview) else memoryview(raw)
        if self.ros1:
            return store.deserialize_ros1(view, msgtype)
        return store.deserialize_cdr(view, msgtype)

    def close(self) -> None:
        """Close every reader that was opened."""
        for r in self._readers:
            try:
                r.close()
            except Exception:  # noqa: S110 - closing a reader that failed to open
                pass
        self._readers = []


def _uncompressed_ros1(reader: Any) -> bool:
    """Whether every chunk of a rosbags ROS 1 reader is stored without compression."""
    from rosbags.rosbag1.reader import decompressors

    identity = decompressors["none"]
    chunks = getattr(reader, "chunks", None)
    return isinstance(chunks, dict) and bool(chunks) and all(
        getattr(c, "decompressor", None) is identity for c in chunks.values())


def _ros1_direct(reader: Any, conns: list[Connection]) -> Iterator[tuple[int, str, bytes | memoryview]]:
    """Messages of an uncompressed ROS 1 bag read straight from the file, one copy per payload.

    rosbags reads a whole chunk and then copies each message out of it; for
    uncompressed chunks the index already gives each message's place, so it is
    read once, directly. The same records, in the same (index time) order.
    """
    from rosbags.rosbag1 import ReaderError
    from rosbags.rosbag1.reader import Header, RecordType, read_uint32

    topic_of = {c.id: c.topic for c in reader.connections}
    indexes = [reader.indexes[c.id] for c in conns]
    with open(reader.path, "rb") as fh:
        for entry in heapq.merge(*indexes):
            chunk = reader.chunks[entry.chunk_pos]
            fh.seek(chunk.datapos + entry.offset)
            while True:
                header = Header.read(fh)
                op = header.get_uint8("op")
                if op != RecordType.CONNECTION:
                    break
                fh.seek(read_uint32(fh), os.SEEK_CUR)
            if op != RecordType.MSGDATA:
                raise ReaderError("Expected to find message data.")
            size = read_uint32(fh)
            data = fh.read(size)
            if len(data) != size:
                raise ReaderError("Message data is truncated.")
            yield entry.time, topic_of[header.get_uint32("conn")], data


def _mcap_direct(reader: Any, conns: list[Connection]) -> Iterator[tuple[int, str, bytes | memoryview]]:
    """Messages of a chunked MCAP file with no copy beyond reading (and decompressing) each chunk.

    rosbags copies every message out of its chunk twice; here each payload is a
    memoryview slice of its chunk. Chunks are merged lazily by their start time
    (a chunk is read only when its messages are due), and the messages of one
    chunk are sorted by log time, as MCAP does not require them in order.
    """
    from rosbags.rosbag2.storage_mcap import decompress

    topic_of = {c.id: c.topic for c in conns}
    fh = open(reader.path, "rb")  # noqa: SIM115 - closed in the finally below

    def chunk_records(chunk: Any) -> Iterator[tuple[int, str | None, memoryview | None]]:
        yield chunk.message_start_time, None, None  # placeholder: the merge peeks without reading
        fh.seek(chunk.chunk_start_offset + 9 + 24)
        (crc,) = struct.unpack("<I", fh.read(4))
        fh.seek(chunk.chunk_start_offset + 9 + 40 + len(chunk.compression))
        data = fh.read(chunk.compressed_size)
        if chunk.compression:
            data = decompress(data, chunk.compression, chunk.uncompressed_size, crc)
        view = memoryview(data)
        out = []
        pos, end = 0, len(view)
        while pos + 9 <= end:
            op = view[pos]
            (size,) = struct.unpack_from("<Q", view, pos + 1)
            if op == 0x05:
                channel, _seq, log_time, _pub = struct.unpack_from("<HIQQ", view, pos + 9)
                if channel in topic_of:
                    out.append((log_time, topic_of[channel], view[pos + 9 + 22: pos + 9 + size]))
            pos += 9 + size
        out.sort(key=lambda rec: rec[0])
        yield from out

    try:
        gens = [chunk_records(c) for c in reader.chunks if any(c.channel_count.get(cid, 0) for cid in topic_of)]
        for t_ns, topic, raw in heapq.merge(*gens, key=lambda rec: rec[0]):
            if topic is not None and raw is not None:
                yield t_ns, topic, raw
    finally:
        fh.close()
