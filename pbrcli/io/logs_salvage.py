"""Reading what is left of a damaged log: ROS 1 bags and MCAP files scanned record by record.

A recorder that dies (battery, crash, full card) leaves a ROS 1 bag without
its index, which rosbag writes only when it closes, or an MCAP file without
its summary and closing magic. rosbags refuses both. A survey flight cannot
be flown again, so when the indexed readers fail, :func:`open_salvaged`
reads the file from its start, one record after the other, as
``rosbag reindex`` would (:mod:`pbrcli.io.logs_salvage_records`): a chunk
whose content does not parse or decompress is skipped, damage in a record's
frame is skipped up to the next intact chunk, and an uncompressed chunk the
file ends inside gives its complete messages. What was read is kept, and
warnings say where the damage is and what was lost.

Messages come in log time order: each record holding messages is read when
its earliest message is due (a lazy merge of the records, as the indexed
MCAP reader does with its chunks). Decoding is the indexed reader's
(:class:`~pbrcli.io.logs_rosbags.RosbagsBackend`), with a type store built
from the definitions found in the file.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from pbrcli.io.logs_rosbags import RosbagsBackend, _embedded_types
from pbrcli.io.logs_salvage_records import Damage, Scan, mcap_unit, ros1_unit, scan_units
from pbrcli.io.typestore import build_typestore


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
        orphans = sum(n for s in scans for cid, n in s.counts.items() if cid not in s.connections)
        if orphans:
            self.warnings.append(f"{orphans} messages skipped: their topic and type were defined in the "
                                 "damaged part of the log")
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
