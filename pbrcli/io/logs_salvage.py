"""Reading what is left of a damaged log: ROS 1 bags and MCAP files scanned record by record.

A recorder that dies (battery, crash, full card) leaves a ROS 1 bag without
its index, which rosbag writes only when it closes, or an MCAP file without
its summary and closing magic. rosbags refuses both. A survey flight cannot
be flown again, so when the indexed readers fail, :func:`open_salvaged`
reads the file from its start, one record after the other, as
``rosbag reindex`` would, and stops at the first record that does not parse
(or skips a damaged chunk whose frame is intact). What was read is kept, and
a warning says where the damage is and what was lost.

Record layouts (from the format specifications):

- ROS 1 bag 2.0: ``<u32 header_len><header><u32 data_len><data>``; the header
  is fields ``<u32 len>name=value``; ``op`` 0x05 is a chunk (``compression``
  none, bz2 or lz4; its data holds connection (0x07) and message (0x02)
  records), 0x03 the bag header, 0x04 / 0x06 index records.
- MCAP: ``<u8 opcode><u64 length><content>`` after an 8 byte magic; schemas
  (0x03), channels (0x04), messages (0x05) and chunks (0x06) holding them;
  strings are ``<u32 len><utf-8>``.

Messages are yielded sorted within each chunk and in file order across
chunks (recorders write chunks in time order). Decoding is the indexed
reader's (:class:`~pbrcli.io.logs_rosbags.RosbagsBackend`), with a type
store built from the definitions found in the file.
"""

from __future__ import annotations

import contextlib
import heapq
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from rosbags.interfaces import (
    Connection,
    ConnectionExtRosbag1,
    ConnectionExtRosbag2,
    MessageDefinition,
    MessageDefinitionFormat,
)
from rosbags.typesys.msg import normalize_msgtype

from pbrcli.io.logs_base import one_line
from pbrcli.io.logs_rosbags import RosbagsBackend, _embedded_types
from pbrcli.io.typestore import build_typestore

#: A record header or non-chunk record larger than this is taken for damage, not read.
MAX_HEADER = 1 << 20
#: A chunk larger than this is taken for damage (recorders write chunks of a few MiB).
MAX_CHUNK = 1 << 30

Record = tuple[int, int, bytes | memoryview]  # (log_time_ns, connection id, raw)


class Damage(Exception):
    """A record that does not parse: where (byte offset) and what."""

    def __init__(self, offset: int, problem: str) -> None:
        super().__init__(problem)
        self.offset = offset
        self.problem = problem


@dataclass
class Scan:
    """What one pass over a file found: connections, counts, times, and the damage."""

    path: Path
    size: int
    connections: dict[int, Connection] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    messages: int = 0
    indexed: int | None = None  # messages the index's chunk records list (ROS 1), when it was read
    damage: list[str] = field(default_factory=list)
    stopped_at: int | None = None
    units: list[tuple[int, int]] = field(default_factory=list)  # (offset, earliest log time) holding messages
    schemas: dict[int, tuple[str, str, str]] = field(default_factory=dict)  # MCAP: id -> (name, encoding, text)


def _fields(header: bytes, offset: int) -> dict[bytes, bytes]:
    out = {}
    pos = 0
    while pos < len(header):
        if pos + 4 > len(header):
            raise Damage(offset, "a record header ends inside a field")
        (n,) = struct.unpack_from("<I", header, pos)
        item = header[pos + 4: pos + 4 + n]
        if len(item) != n or b"=" not in item:
            raise Damage(offset, "a record header field is malformed")
        name, _, value = item.partition(b"=")
        out[name] = value
        pos += 4 + n
    return out


def _ros1_record(buf: BinaryIO | memoryview, pos: int, end: int, limit: int) -> tuple[dict[bytes, bytes], int, int]:
    """(header fields, data start, data end) of the ROS 1 record at ``pos`` (file or chunk bytes)."""
    def read(at: int, n: int) -> bytes:
        if isinstance(buf, memoryview):
            return bytes(buf[at: at + n])
        buf.seek(at)
        return buf.read(n)

    raw = read(pos, 4)
    if len(raw) < 4:
        raise Damage(pos, "the file ends inside a record")
    (hlen,) = struct.unpack("<I", raw)
    if hlen > MAX_HEADER or pos + 8 + hlen > end:
        raise Damage(pos, "a record header length runs past the end (truncated or corrupt)")
    fields = _fields(read(pos + 4, hlen), pos)
    (dlen,) = struct.unpack("<I", read(pos + 4 + hlen, 4))
    start = pos + 8 + hlen
    if dlen > limit or start + dlen > end:
        raise Damage(pos, "a record's data runs past the end (truncated or corrupt)")
    return fields, start, start + dlen


def _ros1_decompress(kind: bytes, data: bytes, size: int, offset: int) -> bytes:
    from rosbags.rosbag1.reader import decompressors

    name = kind.decode("ascii", "replace")
    if name not in decompressors:
        raise Damage(offset, f"a chunk with unknown compression {name!r}")
    try:
        out: bytes = decompressors[name](data)
    except Exception as exc:  # noqa: BLE001 - bz2/lz4 raise several kinds on corrupt input
        raise Damage(offset, f"a chunk does not decompress ({one_line(exc)})") from None
    if len(out) != size:
        raise Damage(offset, "a chunk's size disagrees with its header")
    return out


def _ros1_connection(fields: dict[bytes, bytes], data: bytes, offset: int) -> Connection:
    try:
        cid = struct.unpack("<I", fields[b"conn"])[0]
        topic = fields[b"topic"].decode()
        more = _fields(data, offset)
        msgtype = normalize_msgtype(more[b"type"].decode())
        msgdef = more.get(b"message_definition", b"").decode()
    except (KeyError, struct.error, UnicodeDecodeError, ValueError) as exc:
        raise Damage(offset, f"a connection record is malformed ({one_line(exc)})") from None
    return Connection(cid, topic, msgtype, MessageDefinition(MessageDefinitionFormat.MSG, msgdef),
                      more.get(b"md5sum", b"").decode(errors="replace"), 0,
                      ConnectionExtRosbag1(more.get(b"callerid", b"").decode(errors="replace") or None,
                                           int(more.get(b"latching", b"0") or b"0")), None)


def _ros1_chunk_records(data: memoryview, scan: Scan, base: int) -> list[Record]:
    out: list[Record] = []
    pos = 0
    while pos < len(data):
        fields, a, b = _ros1_record(data, pos, len(data), len(data))
        op = fields.get(b"op", b"\x00")[0]
        if op == 0x07:
            conn = _ros1_connection(fields, bytes(data[a:b]), base + pos)
            scan.connections.setdefault(conn.id, conn)
        elif op == 0x02:
            try:
                cid = struct.unpack("<I", fields[b"conn"])[0]
                sec, nsec = struct.unpack("<II", fields[b"time"])
            except (KeyError, struct.error):
                raise Damage(base + pos, "a message record is malformed") from None
            out.append((sec * 1_000_000_000 + nsec, cid, data[a:b]))
        pos = b
    return out


def ros1_unit(fh: BinaryIO, pos: int, scan: Scan) -> tuple[list[Record], int]:
    """The messages of the top-level ROS 1 record at ``pos`` (a chunk's, sorted by time) and the next offset.

    Raises :class:`Damage` when the record's frame does not parse; a chunk
    whose content is damaged gives no message and a note in ``scan.damage``.
    """
    fields, a, b = _ros1_record(fh, pos, scan.size, MAX_CHUNK)
    op = fields.get(b"op", b"\x00")[0]
    recs: list[Record] = []
    if op == 0x05:
        try:
            (size,) = struct.unpack("<I", fields.get(b"size", b"\0\0\0\0"))
            fh.seek(a)
            data = _ros1_decompress(fields.get(b"compression", b"none"), fh.read(b - a), size, pos)
            recs = _ros1_chunk_records(memoryview(data), scan, a)
        except Damage as exc:
            scan.damage.append(f"chunk at byte {pos} skipped: {exc.problem}")
            recs = []
    elif op == 0x06:  # chunk info: (connection, count) pairs of one chunk
        fh.seek(a)
        data = fh.read(b - a)
        pairs = len(data) // 8
        counts = struct.unpack(f"<{2 * pairs}I", data[: 8 * pairs])
        scan.indexed = (scan.indexed or 0) + sum(counts[1::2])
    elif op == 0x07:  # the index's copy of a connection (also the only copy of an empty topic's)
        fh.seek(a)
        with contextlib.suppress(Damage):
            conn = _ros1_connection(fields, fh.read(b - a), pos)
            scan.connections.setdefault(conn.id, conn)
    recs.sort(key=lambda r: r[0])
    return recs, b


def _mcap_str(view: memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", view, pos)
    end = pos + 4 + n
    if end > len(view):
        raise struct.error("string runs past its record")
    return bytes(view[pos + 4: end]).decode(), end


def _mcap_records(view: memoryview, scan: Scan, base: int, schemas: dict[int, tuple[str, str, str]],
                  out: list[Record]) -> None:
    """Schemas, channels and messages of a run of MCAP records (a chunk's, or the file's)."""
    pos = 0
    while pos + 9 <= len(view):
        op = view[pos]
        (n,) = struct.unpack_from("<Q", view, pos + 1)
        body = view[pos + 9: pos + 9 + n]
        if len(body) != n:
            raise Damage(base + pos, "a record runs past the end (truncated or corrupt)")
        try:
            if op == 0x03:
                (sid,) = struct.unpack_from("<H", body, 0)
                name, p = _mcap_str(body, 2)
                encoding, p = _mcap_str(body, p)
                (dn,) = struct.unpack_from("<I", body, p)
                schemas[sid] = (name, encoding, bytes(body[p + 4: p + 4 + dn]).decode())
            elif op == 0x04:
                cid, sid = struct.unpack_from("<HH", body, 0)
                topic, p = _mcap_str(body, 4)
                encoding, p = _mcap_str(body, p)
                name, kind, text = schemas.get(sid, ("", "", ""))
                fmt = MessageDefinitionFormat.IDL if kind == "ros2idl" else MessageDefinitionFormat.MSG
                scan.connections.setdefault(cid, Connection(
                    cid, topic, normalize_msgtype(name) if name else "", MessageDefinition(fmt, text), "", 0,
                    ConnectionExtRosbag2(encoding, []), None))
            elif op == 0x05:
                cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", body, 0)
                out.append((log_time, cid, body[22:]))
            elif op == 0x06:
                _t0, _t1, size, crc = struct.unpack_from("<QQQI", body, 0)
                compression, p = _mcap_str(body, 28)
                (rn,) = struct.unpack_from("<Q", body, p)
                data = body[p + 8: p + 8 + rn]
                if compression:
                    from rosbags.rosbag2.storage_mcap import decompress

                    try:
                        data = memoryview(decompress(bytes(data), compression, size, crc))
                    except Exception as exc:  # noqa: BLE001 - zstd/lz4 raise several kinds
                        raise Damage(base + pos, f"a chunk does not decompress ({one_line(exc)})") from None
                elif crc and zlib.crc32(data) != crc:  # 0: no CRC written (rosbags writes none)
                    scan.damage.append(f"chunk at byte {base + pos} fails its CRC: its messages may be corrupt")
                chunk: list[Record] = []
                _mcap_records(data, scan, base + pos, schemas, chunk)
                chunk.sort(key=lambda r: r[0])
                out.extend(chunk)
        except (struct.error, UnicodeDecodeError) as exc:
            raise Damage(base + pos, f"a record is malformed ({one_line(exc)})") from None
        if op in (0x02, 0x0F):  # footer, data end: the summary after it repeats what was read
            return
        pos += 9 + n


def mcap_unit(fh: BinaryIO, pos: int, scan: Scan) -> tuple[list[Record], int]:
    """The messages of the top-level MCAP record at ``pos`` (a chunk's, sorted by time) and the next offset.

    The footer and the data-end record end the data: the next offset is then
    the file's size. Raises :class:`Damage` as :func:`ros1_unit` does.
    """
    fh.seek(pos)
    head = fh.read(9)
    if len(head) < 9:
        raise Damage(pos, "the file ends inside a record (truncated)")
    op = head[0]
    (n,) = struct.unpack_from("<Q", head, 1)
    if n > MAX_CHUNK or pos + 9 + n > scan.size:
        raise Damage(pos, "a record runs past the end of the file (truncated or corrupt)")
    out: list[Record] = []
    fh.seek(pos)
    try:
        _mcap_records(memoryview(fh.read(9 + n)), scan, pos, scan.schemas, out)
    except Damage as exc:
        if op != 0x06:
            raise
        scan.damage.append(f"chunk at byte {pos} skipped: {exc.problem}")
        out = []
    return out, scan.size if op in (0x02, 0x0F) else pos + 9 + n


def scan_units(fh: BinaryIO, scan: Scan, ros1: bool) -> Iterator[tuple[int, list[Record]]]:
    """(offset, messages) of each top-level record from the start, up to the end or the first damage."""
    unit = ros1_unit if ros1 else mcap_unit
    pos = len(b"#ROSBAG V2.0\n") if ros1 else 8
    while pos < scan.size - (0 if ros1 else 8):
        try:
            recs, nxt = unit(fh, pos, scan)
        except Damage as exc:
            scan.damage.append(f"byte {exc.offset}: {exc.problem}")
            scan.stopped_at = exc.offset
            return
        yield pos, recs
        pos = nxt


class SalvageBackend(RosbagsBackend):
    """ROS 1 bags or MCAP files read by scanning their records (see the module notes).

    ``problem`` is why the indexed reader failed; ``missing`` lists files of a
    split bag that are gone. Raises :class:`Damage` at construction when
    nothing at all can be read.
    """

    def __init__(self, paths: list[Path], files: list[Path], ros1: bool, problem: str,
                 missing: tuple[Path, ...] = (), distro: str | None = None, index_count: int | None = None) -> None:
        self._files = files
        self._problem = problem
        self._missing = missing
        self._given_distro = distro
        self._given_index = index_count
        super().__init__(paths, ros1)

    def _open(self) -> None:
        self._readers = []
        self._message_compressed = False
        self._storages = []
        scans = []
        for path in self._files:
            scan = Scan(path, path.stat().st_size)
            with open(path, "rb") as fh:
                for pos, recs in scan_units(fh, scan, self.ros1):
                    if not recs:
                        continue
                    scan.units.append((pos, recs[0][0]))
                    for _t, cid, _raw in recs:
                        scan.counts[cid] = scan.counts.get(cid, 0) + 1
                    scan.messages += len(recs)
                    scan.start_ns = min(recs[0][0], recs[0][0] if scan.start_ns is None else scan.start_ns)
                    scan.end_ns = max(recs[-1][0], recs[-1][0] if scan.end_ns is None else scan.end_ns)
            scans.append(scan)
        self._scans = scans
        total = sum(s.messages for s in scans)
        if total == 0:
            raise Damage(0, "no message could be read")
        indexed = [s.indexed for s in scans if s.indexed is not None]
        self.index_count = (self._given_index if self._given_index is not None
                            else sum(indexed) if len(indexed) == len(scans) else total)
        self.storage = "ros1" if self.ros1 else self._storage_name()
        conns = [c._replace(msgcount=s.counts.get(c.id, 0)) for s in scans for c in s.connections.values()]
        self.topic_formats = {c.topic: "ros1" if self.ros1 else getattr(c.ext, "serialization_format", "cdr")
                              for c in conns}
        if any(f not in ("ros1", "cdr") for f in self.topic_formats.values()):
            raise Damage(0, "not a ROS log (non-CDR channels): nothing to salvage as ROS messages")
        self.topic_types = {}
        self.topic_counts = {}
        for c in conns:
            self.topic_types.setdefault(c.topic, c.msgtype)
            self.topic_counts[c.topic] = self.topic_counts.get(c.topic, 0) + c.msgcount
        self.start_ns = min(s.start_ns for s in scans if s.start_ns is not None)
        self.end_ns = max(s.end_ns for s in scans if s.end_ns is not None)
        self.warnings.append(f"the log is damaged ({self._problem}); read it record by record instead")
        for s in scans:
            name = "" if s.path == self.paths[0] else f"{s.path.name}: "
            for text in s.damage:
                self.warnings.append(f"{name}{text}")
            if s.stopped_at is not None:
                upto = ((s.end_ns or self.start_ns) - self.start_ns) / 1e9
                self.warnings.append(
                    f"{name}read {s.messages} messages, up to {upto:.1f} s into the log; the last "
                    f"{s.size - s.stopped_at} bytes (from byte {s.stopped_at} of {s.size}) are lost")
        for p in self._missing:
            self.warnings.append(f"{p.name}, a part of this split bag, is missing: its messages are lost")
        embedded = _embedded_types(conns, self.warnings)
        self._defined = set(embedded)
        self._distro = self._given_distro
        self.typestore = build_typestore(ros1=self.ros1, distro=self._distro, embedded=embedded)
        self._alt_stores = {}

    def records(self, topics: set[str] | None) -> Iterator[tuple[int, str, bytes | memoryview]]:
        """The messages of the chosen topics, merged in log time order.

        Each record holding messages is read again only when its earliest
        message is due (a lazy merge), so that memory holds a few chunks.
        """
        handles = []
        gens = []
        unit = ros1_unit if self.ros1 else mcap_unit

        def read(fh: BinaryIO, scan: Scan, pos: int, t0: int,
                 topic_of: dict[int, str]) -> Iterator[tuple[int, str, bytes | memoryview | None]]:
            yield t0, "", None  # the merge peeks at this without reading the record
            recs, _ = unit(fh, pos, scan)
            for t, cid, raw in recs:
                topic = topic_of.get(cid)
                if topic is not None and (topics is None or topic in topics):
                    yield t, topic, raw

        try:
            for s in self._scans:
                fh = open(s.path, "rb")  # noqa: SIM115 - closed in the finally below
                handles.append(fh)
                again = Scan(s.path, s.size, schemas=dict(s.schemas))
                topic_of = {cid: c.topic for cid, c in s.connections.items()}
                gens += [read(fh, again, pos, t0, topic_of) for pos, t0 in s.units]
            for t, topic, raw in heapq.merge(*gens, key=lambda rec: rec[0]):
                if raw is not None:
                    yield t, topic, raw
        finally:
            for fh in handles:
                fh.close()

    def close(self) -> None:
        """Nothing stays open between reads."""
        self._readers = []


def ros2_parts(folder: Path) -> tuple[list[Path], list[Path], str | None, int | None] | None:
    """(present files, missing files, ROS distribution, message count) of a ROS 2 MCAP bag folder.

    None when its metadata.yaml does not read as an MCAP bag's (that is a
    problem to report, not damage to read around).
    """
    from ruamel.yaml import YAML

    try:
        info = YAML(typ="safe").load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        if info.get("storage_identifier") != "mcap" or info.get("compression_mode"):
            return None
        formats = {t["topic_metadata"].get("serialization_format") for t in info["topics_with_message_count"]}
        if formats - {"cdr"}:
            return None
        names = [str(n) for n in info["relative_file_paths"]]
        count = int(info["message_count"])
    except Exception:  # noqa: BLE001 - any malformed metadata: not ours to salvage
        return None
    files = [folder / n for n in names]
    present = [f for f in files if f.is_file()]
    return present, [f for f in files if not f.is_file()], info.get("ros_distro"), count


def open_salvaged(paths: list[Path], kind: str, problem: str) -> SalvageBackend | None:
    """A :class:`SalvageBackend` over what can be read of the log, or None when nothing can.

    ``kind`` is the sniffed format ("ros1", "mcap" or "ros2-dir"); a ROS 2
    bag folder is salvaged only when its metadata.yaml is that of an
    uncompressed MCAP bag.
    """
    missing: tuple[Path, ...] = ()
    distro = None
    count = None
    files = list(paths)
    if kind == "ros2-dir":
        parts = ros2_parts(paths[0])
        if parts is None or not parts[0]:
            return None
        files, gone, distro, count = parts
        missing = tuple(gone)
    elif kind not in ("ros1", "mcap"):
        return None
    try:
        return SalvageBackend(list(paths), files, kind == "ros1", problem, missing, distro, count)
    except (Damage, OSError):
        return None
