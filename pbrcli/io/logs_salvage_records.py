"""The record layer of damaged-log reading: ROS 1 bag and MCAP records parsed one at a time.

:func:`scan_units` walks a file from its start, top-level record after
top-level record, and yields the messages of each; a record whose frame
does not parse is damage, from which :func:`resync` looks for the next intact
chunk. See :mod:`pbrcli.io.logs_salvage` for why and how it is used.

Record layouts (from the format specifications):

- ROS 1 bag 2.0: ``<u32 header_len><header><u32 data_len><data>``; the header
  is fields ``<u32 len>name=value``; ``op`` 0x05 is a chunk (``compression``
  none, bz2 or lz4; its data holds connection (0x07) and message (0x02)
  records), 0x03 the bag header, 0x04 / 0x06 index records.
- MCAP: ``<u8 opcode><u64 length><content>`` after an 8 byte magic; schemas
  (0x03), channels (0x04), messages (0x05) and chunks (0x06) holding them;
  strings are ``<u32 len><utf-8>``.
"""

from __future__ import annotations

import contextlib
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

#: A record header or non-chunk record larger than this is taken for damage, not read.
MAX_HEADER = 1 << 20
#: A chunk larger than this is taken for damage (recorders write chunks of a few MiB).
MAX_CHUNK = 1 << 30

Record = tuple[int, int, bytes | memoryview]  # (log_time_ns, connection id, raw)


class Damage(ValueError):
    """A record that does not parse: where (byte offset) and what.

    A ValueError, so that one raised while streaming (a file that changed
    since it was opened, e.g. a recording still being written) ends the
    stream with LogReader's warning, like any other read failure.
    """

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


def _ros1_chunk_records(data: memoryview, scan: Scan, base: int, cut: bool = False) -> list[Record]:
    """Connections and messages of a chunk's records; with ``cut`` (a chunk the file ends inside),
    the complete records before the cut, noting where it is."""
    out: list[Record] = []
    pos = 0
    while pos < len(data):
        try:
            fields, a, b = _ros1_record(data, pos, len(data), len(data))
        except Damage:
            if not cut:
                raise
            scan.stopped_at = base + pos
            return out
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


def _ros1_cut_chunk(fh: BinaryIO, pos: int, scan: Scan) -> list[Record] | None:
    """The messages of an uncompressed chunk that the file ends inside (a recorder killed mid-chunk).

    None when the record at ``pos`` is not such a chunk.
    """
    fh.seek(pos)
    raw = fh.read(4)
    if len(raw) < 4:
        return None
    (hlen,) = struct.unpack("<I", raw)
    if hlen > MAX_HEADER or pos + 8 + hlen > scan.size:
        return None
    try:
        fields = _fields(fh.read(hlen), pos)
    except Damage:
        return None
    if fields.get(b"op") != b"\x05" or fields.get(b"compression", b"none") != b"none":
        return None
    start = pos + 8 + hlen
    fh.seek(start)
    recs = _ros1_chunk_records(memoryview(fh.read(scan.size - start)), scan, start, cut=True)
    if scan.stopped_at is None:
        scan.stopped_at = scan.size
    scan.damage.append(f"the file ends inside the chunk at byte {pos}: its first {len(recs)} messages read")
    recs.sort(key=lambda r: r[0])
    return recs


def ros1_unit(fh: BinaryIO, pos: int, scan: Scan) -> tuple[list[Record], int]:
    """The messages of the top-level ROS 1 record at ``pos`` (a chunk's, sorted by time) and the next offset.

    Raises :class:`Damage` when the record's frame does not parse; a chunk
    whose content is damaged gives no message and a note in ``scan.damage``.
    """
    try:
        fields, a, b = _ros1_record(fh, pos, scan.size, MAX_CHUNK)
    except Damage:
        cut = _ros1_cut_chunk(fh, pos, scan)
        if cut is None:
            raise
        return cut, scan.size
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
        if op == 0x02:  # the footer: only the closing magic follows
            return
        pos += 9 + n


def _mcap_cut_chunk(fh: BinaryIO, pos: int, scan: Scan) -> list[Record] | None:
    """The messages of an uncompressed MCAP chunk that the file ends inside, or None."""
    fh.seek(pos + 9)
    body = memoryview(fh.read(scan.size - pos - 9))
    try:
        compression, p = _mcap_str(body, 28)
    except (struct.error, UnicodeDecodeError):
        return None
    if compression:
        return None
    records = body[p + 8:]
    out: list[Record] = []
    k = 0
    # Complete records only: the run of records ends where one would run past the cut.
    while k + 9 <= len(records):
        (n,) = struct.unpack_from("<Q", records, k + 1)
        if k + 9 + n > len(records):
            break
        k += 9 + n
    try:
        _mcap_records(records[:k], scan, pos + 9 + p + 8, scan.schemas, out)
    except Damage:
        return None
    scan.stopped_at = pos + 9 + p + 8 + k
    scan.damage.append(f"the file ends inside the chunk at byte {pos}: its first {len(out)} messages read")
    out.sort(key=lambda r: r[0])
    return out


def mcap_unit(fh: BinaryIO, pos: int, scan: Scan) -> tuple[list[Record], int]:
    """The messages of the top-level MCAP record at ``pos`` (a chunk's, sorted by time) and the next offset.

    The footer ends the file: the next offset is then the file's size. Raises :class:`Damage` as :func:`ros1_unit` does.
    """
    fh.seek(pos)
    head = fh.read(9)
    if len(head) < 9:
        raise Damage(pos, "the file ends inside a record (truncated)")
    op = head[0]
    (n,) = struct.unpack_from("<Q", head, 1)
    if n > MAX_CHUNK or pos + 9 + n > scan.size:
        if op == 0x06 and n <= MAX_CHUNK:
            cut = _mcap_cut_chunk(fh, pos, scan)
            if cut is not None:
                return cut, scan.size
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
    # Read on past the data end: the summary repeats schemas and channels, the only copy left
    # of those whose first use was in a damaged chunk.
    return out, scan.size if op == 0x02 else pos + 9 + n


def scan_units(fh: BinaryIO, scan: Scan, ros1: bool) -> Iterator[tuple[int, list[Record]]]:
    """(offset, messages) of each top-level record from the start, up to the end or the first damage."""
    unit = ros1_unit if ros1 else mcap_unit
    pos = len(b"#ROSBAG V2.0\n") if ros1 else 8
    while pos < scan.size - (0 if ros1 else 8):
        try:
            recs, nxt = unit(fh, pos, scan)
        except Damage as exc:
            found = resync(fh, exc.offset + 1, scan.size, ros1)
            if found is None:
                scan.damage.append(f"byte {exc.offset}: {exc.problem}")
                scan.stopped_at = exc.offset
                return
            scan.damage.append(f"bytes {exc.offset} to {found} skipped: {exc.problem}")
            pos = found
            continue
        yield pos, recs
        pos = nxt


def _ros1_chunk_at(fh: BinaryIO, field_at: int, size: int) -> int | None:
    """The start of a ROS 1 chunk record whose header holds an ``op`` field at ``field_at``, if any."""
    for start in range(field_at - 4, max(field_at - 4 - 256, -1), -1):
        try:
            fields, _a, _b = _ros1_record(fh, start, size, MAX_CHUNK)
        except Damage:
            continue
        if fields.get(b"op") == b"\x05":
            return start
    return None


def _mcap_chunk_at(window: bytes, k: int, left: int) -> bool:
    """Whether an MCAP chunk record plausibly starts at ``window[k]`` (``left`` bytes of file from there)."""
    if k + 9 + 44 > len(window):
        return False
    (n,) = struct.unpack_from("<Q", window, k + 1)
    if n < 40 or 9 + n > left:
        return False
    (clen,) = struct.unpack_from("<I", window, k + 9 + 28)
    if clen > 8 or k + 9 + 32 + clen + 8 > len(window):
        return False
    if window[k + 9 + 32: k + 9 + 32 + clen] not in (b"", b"zstd", b"lz4"):
        return False
    (rn,) = struct.unpack_from("<Q", window, k + 9 + 32 + clen)
    return bool(rn == n - 40 - clen)


def resync(fh: BinaryIO, start: int, size: int, ros1: bool) -> int | None:
    """The offset of the next intact chunk record at or after ``start`` (damage skipped), or None.

    ROS 1: a header field ``op=0x05`` whose record parses; MCAP: opcode 0x06
    whose length, compression name and records length agree.
    """
    step = 1 << 20
    pos = start
    while pos < size:
        fh.seek(pos)
        window = fh.read(step + 4096)
        if ros1:
            k = window.find(b"\x04\x00\x00\x00op=\x05")
            while 0 <= k < step:
                found = _ros1_chunk_at(fh, pos + k, size)
                if found is not None and found >= start:
                    return found
                k = window.find(b"\x04\x00\x00\x00op=\x05", k + 1)
        else:
            k = window.find(b"\x06")
            while 0 <= k < step:
                if _mcap_chunk_at(window, k, size - pos - k):
                    return pos + k
                k = window.find(b"\x06", k + 1)
        pos += step
    return None
