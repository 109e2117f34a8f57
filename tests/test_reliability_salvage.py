"""Reading damaged logs as far as they go (pbrcli.io.logs_salvage and LogReader's partial reads).

Each test damages a copy of a small three-chunk flight and checks that what
is read is exactly the original's messages before the damage (topic, log
time, bytes), that a LogWarning says what was lost, and that a log of which
nothing can be read is still one LogError.
"""

from __future__ import annotations

import shutil
import struct
import warnings
from collections import Counter
from pathlib import Path

import faults
import pytest
from test_io_fixtures import COLOR, POSE, write_flight

from pbrcli.errors import LogError
from pbrcli.io import messages as conv
from pbrcli.io.logs import LogWarning, open_log

N = 150  # frames: three chunks of about 1 MiB


def _all(path: Path) -> tuple[list[tuple[str, float, bytes]], list[str]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LogWarning)
        with open_log(path) as log:
            msgs = [(m.topic, m.log_time, bytes(m.raw)) for m in log.messages()]
    return msgs, [str(w.message) for w in caught if issubclass(w.category, LogWarning)]


@pytest.fixture(scope="module")
def flights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("flights")
    return {name: write_flight(root / name.replace("-", "_"), fmt, n=N, compression=comp)
            for name, fmt, comp in [("ros1", "ros1", None), ("ros1-bz2", "ros1", "bz2"), ("ros1-lz4", "ros1", "lz4"),
                                    ("mcap", "mcap", None), ("ros2-mcap", "ros2-mcap", None),
                                    ("ros2-mcap-zstd", "ros2-mcap", "zstd")]}


def _damaged_copy(src: Path, tmp: Path) -> tuple[Path, Path]:
    """(the log to open, its storage file to damage) for a copy of ``src``."""
    if src.is_dir():
        dst = faults.copy_bag_folder(src, tmp / src.name)
        return dst, faults.bag_file(dst)
    dst = tmp / src.name
    shutil.copy(src, dst)
    return dst, dst


@pytest.mark.parametrize("name", ["ros1", "ros1-bz2", "ros1-lz4", "mcap", "ros2-mcap", "ros2-mcap-zstd"])
@pytest.mark.parametrize("where", ["mid chunk 1", "mid chunk 2", "mid chunk 3", "after the data"])
def test_a_truncated_log_reads_up_to_the_damage(flights: dict[str, Path], tmp_path: Path, name: str,
                                                where: str) -> None:
    src = flights[name]
    full, _ = _all(src)
    log, storage = _damaged_copy(src, tmp_path)
    recs = faults.records_of(storage)
    chunks = [r for r in recs if r.kind == "chunk"]
    assert len(chunks) == 3
    cut = {"mid chunk 1": chunks[0].middle, "mid chunk 2": chunks[1].middle, "mid chunk 3": chunks[2].middle,
           "after the data": (chunks[2].end + storage.stat().st_size) // 2}[where]
    faults.write_truncated(storage, storage.with_suffix(".cut"), cut)
    storage.with_suffix(".cut").replace(storage)
    if where == "mid chunk 1" and name.endswith(("bz2", "lz4", "zstd")):
        # A compressed chunk cut in the middle does not decompress and nothing comes before it:
        # the promise then is one clear error naming the log, not an empty result.
        with pytest.raises(LogError) as err:
            _all(log)
        assert "\n" not in str(err.value) and str(log.name) in str(err.value)
        return
    got, warned = _all(log)
    # Only the original's messages (bytes and times exact), in log time order.
    assert 0 < len(got) <= len(full)
    assert not Counter(got) - Counter(full)
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)
    if where == "after the data":
        assert len(got) == len(full)  # the index was cut, every message survives
    else:
        assert len(got) < len(full)
        assert any("lost" in w and "bytes" in w for w in warned), warned
    assert any("damaged" in w for w in warned), warned
    with open_log(log) as reader:  # and they decode
        poses = [conv.to_pose(m.decode(), m.msgtype) for m in reader.messages([POSE])]
    assert poses and all(p.t > 0 for p in poses)


@pytest.mark.parametrize("name", ["ros1", "ros1-bz2", "mcap"])
def test_a_corrupt_chunk_is_skipped_and_the_chunks_after_it_are_read(flights: dict[str, Path], tmp_path: Path,
                                                                     name: str) -> None:
    src = flights[name]
    full, _ = _all(src)
    log, storage = _damaged_copy(src, tmp_path)
    data = bytearray(storage.read_bytes())
    chunks = [r for r in faults.records_of(storage) if r.kind == "chunk"]
    mid = chunks[1]
    # Garbage over the first records inside the second chunk (its frame, the record length, intact);
    # the end of the file cut off, so that the indexed reader gives up.
    start = mid.start + 200 if name.endswith("bz2") else faults.content_start(storage, mid)
    data[start: start + 4096] = bytes((k * 37 + 11) % 256 for k in range(4096))
    storage.write_bytes(bytes(data[: (chunks[2].end + len(data)) // 2]))
    got, warned = _all(log)
    assert any("skipped" in w for w in warned), warned
    t_last = max(t for _, t, _ in full)
    assert max(t for _, t, _ in got) == t_last  # the third chunk was read
    assert not Counter(got) - Counter(full) and len(got) < len(full)  # nothing invented, something lost
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)


def test_a_removed_chunk_is_noticed_from_the_index(flights: dict[str, Path], tmp_path: Path) -> None:
    src = flights["ros1"]
    full, _ = _all(src)
    chunks = [r for r in faults.records_of(src) if r.kind == "chunk"]
    bad = faults.write_without(src, tmp_path / "cut.bag", chunks[1])
    got, warned = _all(bad)
    assert set(got) < set(full) and len(got) < len(full)
    assert any(f"the index says {len(full)} messages but the data files hold {len(got)}" in w for w in warned), warned


def test_a_split_bag_missing_a_part_reads_the_parts_present(flights: dict[str, Path], tmp_path: Path) -> None:
    full, _ = _all(flights["ros2-mcap"])
    parts = faults.write_split_ros2(flights["ros2-mcap"], tmp_path / "split", parts=3)
    assert sorted(_all(tmp_path / "split")[0]) == sorted(full)
    parts[1].unlink()
    got, warned = _all(tmp_path / "split")
    assert set(got) < set(full) and len(got) < len(full)
    assert any(parts[1].name in w and "missing" in w for w in warned), warned
    assert any(f"the index says {len(full)} messages" in w for w in warned), warned


def test_nothing_readable_is_still_one_log_error(flights: dict[str, Path], tmp_path: Path) -> None:
    for name in ("ros1", "mcap"):
        src = flights[name]
        first = next(r for r in faults.records_of(src) if r.kind == "chunk")
        cut = faults.write_truncated(src, tmp_path / f"head{src.suffix}", first.start - 20)
        with pytest.raises(LogError) as err:
            open_log(cut)
        assert str(cut) in str(err.value) and "\n" not in str(err.value)


def test_metadata_problems_are_not_salvaged(flights: dict[str, Path], tmp_path: Path) -> None:
    log = faults.copy_bag_folder(flights["ros2-mcap"], tmp_path / "bag")
    meta = log / "metadata.yaml"
    meta.write_text(meta.read_text().replace("storage_identifier: mcap", "storage_identifier: sqlite3"))
    with pytest.raises(LogError):
        open_log(log)


def test_a_read_that_fails_midway_keeps_the_messages_before_it(flights: dict[str, Path],
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    full, _ = _all(flights["ros1"])
    from pbrcli.io.logs_rosbags import RosbagsBackend

    real = RosbagsBackend.records

    def failing(self: RosbagsBackend, topics: set[str] | None):  # type: ignore[no-untyped-def]
        for k, rec in enumerate(real(self, topics)):
            if k == 100:
                raise struct.error("unpack requires a buffer of 4 bytes")
            yield rec

    monkeypatch.setattr(RosbagsBackend, "records", failing)
    got, warned = _all(flights["ros1"])
    assert got == full[:100]
    assert any(f"reading stopped after 100 of {len(full)} messages" in w and "the rest is lost" in w
               for w in warned), warned


@pytest.mark.parametrize("name", ["ros1", "mcap"])
def test_damage_in_a_record_frame_is_skipped_to_the_next_chunk(flights: dict[str, Path], tmp_path: Path,
                                                               name: str) -> None:
    src = flights[name]
    full, _ = _all(src)
    recs = faults.records_of(src)
    chunks = [r for r in recs if r.kind == "chunk"]
    # The first chunk's header (ROS 1) or length (MCAP) flipped: the indexed reader and the frame of
    # that record are broken; the second and third chunks are intact.
    # The file's last bytes are cut too, so that the indexed reader cannot step over the damage; the
    # topics' definitions, first written in the lost chunk, survive in the index (ROS 1) or summary (MCAP).
    bad = faults.write_flipped(src, tmp_path / f"bad{src.suffix}", [chunks[0].start + (4 if name == "ros1" else 1)], 8)
    faults.write_truncated(bad, bad.with_suffix(".cut"), src.stat().st_size - 4)
    got, warned = _all(bad.with_suffix(".cut").rename(bad))
    assert any("skipped" in w for w in warned), warned
    assert not Counter(got) - Counter(full) and 0 < len(got) < len(full)
    last_frame = max(t for topic, t, _ in full if topic == COLOR)  # written last, in the third chunk
    assert any(topic == COLOR and t == last_frame for topic, t, _ in got)


def test_a_damaged_bag_header_loses_nothing(flights: dict[str, Path], tmp_path: Path) -> None:
    src = flights["ros1"]
    full, _ = _all(src)
    header = next(r for r in faults.records_of(src) if r.kind == "bag_header")
    got, warned = _all(faults.write_flipped(src, tmp_path / "bad.bag", [header.start + 4], 32))
    assert sorted(got) == sorted(full)
    assert any("damaged" in w for w in warned), warned


def test_a_log_cut_again_while_open_ends_the_stream_with_a_warning(flights: dict[str, Path], tmp_path: Path) -> None:
    """A recording still being written changes under the reader: the stream ends, it does not crash."""
    src = flights["ros1"]
    chunks = [r for r in faults.records_of(src) if r.kind == "chunk"]
    log = faults.write_truncated(src, tmp_path / "live.bag", chunks[2].middle)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LogWarning)
        with open_log(log) as reader:
            log.write_bytes(log.read_bytes()[: chunks[1].middle])
            got = list(reader.messages())
    assert got
    assert any("reading stopped" in str(w.message) for w in caught)


def test_several_ros1_bags_with_one_damaged_are_all_read(flights: dict[str, Path], tmp_path: Path) -> None:
    src = flights["ros1"]
    full, _ = _all(src)
    chunks = [r for r in faults.records_of(src) if r.kind == "chunk"]
    cut = faults.write_truncated(src, tmp_path / "b.bag", chunks[1].middle)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LogWarning)
        with open_log([src, cut]) as log:
            got = [(m.topic, m.log_time, bytes(m.raw)) for m in log.messages()]
    assert len(full) < len(got) < 2 * len(full)
    assert not Counter(got) - Counter(full + full)
    assert not Counter(full) - Counter(got)  # the intact bag entirely
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)
    assert any("b.bag" in str(w.message) and "lost" in str(w.message) for w in caught)
