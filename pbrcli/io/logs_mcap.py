"""Reading MCAP files that rosbags does not take (no ``ros2`` profile) with the ``mcap`` library.

Such files come from non-ROS tools (Foxglove, custom loggers). Messages are
listed and streamed whatever their encoding; :meth:`McapBackend.decode`
understands ``json`` (returns a dict), ``cdr`` with a ``ros2msg``/``ros2idl``
schema and ``ros1`` with a ``ros1msg`` schema (through rosbags' serializers).
Other encodings (protobuf, flatbuffer...) list in ``inspect`` but do not decode.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from mcap.reader import make_reader
from rosbags.serde import SerdeError
from rosbags.typesys import TypesysError

from pbrcli.errors import BadMessage
from pbrcli.io.logs_base import log_error, one_line
from pbrcli.io.typestore import Typesdict, build_typestore, parse_definition

_DECODABLE = {"json", "cdr", "ros1"}


class McapBackend:
    """One MCAP file read through the ``mcap`` library (seeking reader, summary when present)."""

    storage = "mcap"

    def __init__(self, path: Path) -> None:
        self.path = path
        self.warnings: list[str] = []
        self._fh: IO[bytes] | None = open(path, "rb")  # noqa: SIM115 - closed in close()
        try:
            self._open()
        except BaseException:
            self.close()
            raise

    def _open(self) -> None:
        assert self._fh is not None
        reader = make_reader(self._fh)
        summary = reader.get_summary()
        self._reader = reader
        self.topic_types: dict[str, str] = {}
        self.topic_formats: dict[str, str] = {}
        self.topic_counts: dict[str, int] = {}
        self._schema_of: dict[str, Any] = {}
        if summary is None or summary.statistics is None:
            # No summary section: one pass over the file gives topics and counts.
            self._scan(reader)
        else:
            stats = summary.statistics
            for cid, ch in summary.channels.items():
                schema = summary.schemas.get(ch.schema_id)
                self._add_channel(ch.topic, ch.message_encoding, schema)
                self.topic_counts[ch.topic] = self.topic_counts.get(ch.topic, 0) + stats.channel_message_counts.get(cid, 0)
            self.index_count = stats.message_count
            self.start_ns = stats.message_start_time if stats.message_count else 0
            self.end_ns = stats.message_end_time if stats.message_count else 0
        embedded: Typesdict = {}
        for topic, schema in self._schema_of.items():
            if schema is None or schema.encoding not in ("ros2msg", "ros2idl", "ros1msg"):
                continue
            try:
                embedded.update(parse_definition(
                    schema.name if "/msg/" in schema.name else schema.name.replace("/", "/msg/", 1),
                    "idl" if schema.encoding == "ros2idl" else "msg", schema.data.decode("utf-8")))
            except (TypesysError, ValueError, UnicodeDecodeError) as exc:
                self.warnings.append(f"topic {topic}: unreadable schema {schema.name}: {one_line(exc)}")
        ros1 = any(f == "ros1" for f in self.topic_formats.values())
        self.typestore = build_typestore(ros1=ros1, embedded=embedded)

    def _add_channel(self, topic: str, encoding: str, schema: Any) -> None:
        name = schema.name if schema is not None and schema.name else f"({encoding})"
        if schema is not None and schema.encoding in ("ros2msg", "ros2idl", "ros1msg") and "/msg/" not in name:
            name = name.replace("/", "/msg/", 1)
        self.topic_types.setdefault(topic, name)
        self.topic_formats.setdefault(topic, encoding)
        self._schema_of.setdefault(topic, schema)

    def _scan(self, reader: Any) -> None:
        start, end, count = None, None, 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            self._add_channel(channel.topic, channel.message_encoding, schema)
            self.topic_counts[channel.topic] = self.topic_counts.get(channel.topic, 0) + 1
            count += 1
            start = message.log_time if start is None else min(start, message.log_time)
            end = message.log_time if end is None else max(end, message.log_time)
        self.index_count = count
        self.start_ns = start or 0
        self.end_ns = end or 0

    def has_definition(self, topic: str, msgtype: str) -> bool:
        """Whether a topic decodes: JSON always; CDR / ROS 1 when a schema or a store defines the type."""
        enc = self.topic_formats.get(topic, "")
        return enc == "json" or (enc in ("cdr", "ros1") and msgtype in self.typestore.fielddefs)

    def records(self, topics: set[str] | None) -> Iterator[tuple[int, str, bytes | memoryview]]:
        """``(log_time_ns, topic, raw)`` in log time order (the library merges chunks)."""
        for _schema, channel, message in self._reader.iter_messages(
                topics=sorted(topics) if topics is not None else None, log_time_order=True):
            yield message.log_time, channel.topic, message.data

    def decode(self, topic: str, msgtype: str, raw: bytes | memoryview) -> Any:
        """JSON -> dict; CDR / ROS 1 -> rosbags message object; anything else -> LogError."""
        enc = self.topic_formats.get(topic, "")
        if enc not in _DECODABLE:
            raise log_error(f"topic {topic}: message encoding {enc!r} is not supported (json, cdr, ros1 are)", self.path)
        try:
            if enc == "json":
                return json.loads(bytes(raw))
            if msgtype not in self.typestore.fielddefs:
                raise log_error(f"topic {topic}: message type {msgtype} has no definition", self.path)
            if enc == "cdr":
                return self.typestore.deserialize_cdr(raw, msgtype)
            return self.typestore.deserialize_ros1(raw, msgtype)
        except (ValueError, SerdeError, UnicodeDecodeError) as exc:
            raise BadMessage(f"topic {topic}: cannot decode: {one_line(exc)}") from None

    def close(self) -> None:
        """Close the file."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
