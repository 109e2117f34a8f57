"""Data types shared by the log readers: topic summaries, messages, backends."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

from pbrcli.errors import LogError


class LogWarning(UserWarning):
    """A log that reads, but not entirely as its index says (missing messages, bad definitions)."""


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a log.

    ``rate_hz`` is the mean rate over the whole log, ``count / duration`` (Hz;
    0 when the log lasts no time), as ``ros2 bag info`` would suggest it;
    ``definition_available`` says whether pbrmap can decode the messages
    (a definition is stored in the log, shipped with pbrmap, or built in);
    ``serialization`` is how the payloads are encoded ("ros1", "cdr", or an
    MCAP message encoding such as "json").
    """

    name: str
    msgtype: str
    count: int
    rate_hz: float
    definition_available: bool
    serialization: str = "cdr"


@dataclass(frozen=True)
class LogMessage:
    """One message as stored: its topic, type, receive time ``log_time`` (s) and raw bytes.

    :meth:`decode` deserializes on demand, so a consumer that only needs some
    topics (replay from logged boxes skips every image) pays nothing for the rest.
    """

    topic: str
    msgtype: str
    log_time: float
    raw: bytes | memoryview
    _decoder: Callable[[str, str, bytes | memoryview], Any] = field(repr=False, compare=False)

    def decode(self) -> Any:
        """The deserialized message object (rosbags' dataclass, or a dict for JSON MCAP).

        Raises :class:`~pbrcli.errors.LogError` when the type has no definition or
        the serialization is unsupported, :class:`~pbrcli.errors.BadMessage` when
        these bytes do not deserialize.
        """
        return self._decoder(self.topic, self.msgtype, self.raw)


@dataclass(frozen=True)
class RawRecord:
    """What a backend yields: ``(log_time_ns, topic, raw)``."""

    log_time_ns: int
    topic: str
    raw: bytes | memoryview


class Backend(Protocol):
    """What :class:`~pbrcli.io.logs.LogReader` needs from a storage reader."""

    storage: str
    start_ns: int
    end_ns: int
    topic_types: dict[str, str]
    topic_counts: dict[str, int]
    topic_formats: dict[str, str]
    index_count: int
    warnings: list[str]

    def has_definition(self, topic: str, msgtype: str) -> bool:
        """Whether messages of this topic can be decoded."""
        ...

    def records(self, topics: set[str] | None) -> Iterator[tuple[int, str, bytes | memoryview]]:
        """``(log_time_ns, topic, raw)`` in log time order."""
        ...

    def decode(self, topic: str, msgtype: str, raw: bytes | memoryview) -> Any:
        """Deserialize one message."""
        ...

    def close(self) -> None:
        """Release files."""
        ...


def one_line(exc: BaseException | str) -> str:
    """An exception's message on one line (library errors sometimes span several)."""
    text = exc if isinstance(exc, str) else (str(exc) or type(exc).__name__)
    return " ".join(text.split())


def log_error(problem: str, path: Any) -> LogError:
    """A :class:`LogError` with a one-line problem."""
    return LogError(one_line(problem), path)
