"""open_log and LogWriter: every format round-trips, merges, streams, and fails clearly."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from test_io_fixtures import (
    COLOR,
    DEPTH,
    DETS,
    FORMATS,
    POSE,
    T0,
    colour_frame,
    depth_frame,
    flight_counts,
    write_flight,
)

from pbrcli.data import PoseStamped
from pbrcli.errors import BadMessage, LogError, OutputError
from pbrcli.io import messages as conv
from pbrcli.io.logs import LogWarning, open_log
from pbrcli.io.writer import LogWriter


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_counts_order_and_content(tmp_path: Path, fmt: str) -> None:
    path = write_flight(tmp_path / "flight", fmt, n=4)
    expected = flight_counts(4)
    with open_log(path) as log:
        assert log.storage == {"ros1": "ros1", "ros2-sqlite3": "ros2-sqlite3", "ros2-mcap": "ros2-mcap",
                               "mcap": "mcap"}[fmt]
        assert {n: t.count for n, t in log.topics.items()} == expected
        assert log.message_count == sum(expected.values())
        assert all(t.definition_available for t in log.topics.values())
        assert log.start == pytest.approx(T0, abs=1e-6)
        assert log.end == pytest.approx(T0 + 0.35, abs=1e-6)
        assert log.topics[POSE].rate_hz == pytest.approx(8 / 0.35)
        assert log.size_bytes > 4 * 64 * 48 * 3
        times = [m.log_time for m in log.messages()]
        assert len(times) == log.message_count and times == sorted(times)
        colours = [conv.to_image(m.decode(), m.msgtype) for m in log.messages([COLOR])]
        depths = [conv.to_image(m.decode(), m.msgtype) for m in log.messages([DEPTH])]
    assert [c.t for c in colours] == pytest.approx([T0 + 0.1 * i + 0.001 for i in range(4)])
    for i, (c, d) in enumerate(zip(colours, depths, strict=True)):
        np.testing.assert_array_equal(c.pixels, colour_frame(i))
        assert d.is_depth and d.pixels.dtype == np.float32
        np.testing.assert_allclose(d.pixels, depth_frame(i), atol=1e-6)


def test_topic_filter_and_lazy_decode(tmp_path: Path) -> None:
    path = write_flight(tmp_path / "f", "ros1", n=3)
    calls: list[str] = []
    with open_log(path) as log:
        msgs = list(log.messages([POSE, DETS]))
        assert {m.topic for m in msgs} == {POSE, DETS}
        # Nothing is deserialized until asked: patch the decoder to count calls.
        decoder = log._backend.decode  # type: ignore[union-attr]
        msgs2 = [type(m)(m.topic, m.msgtype, m.log_time, m.raw, lambda *a: calls.append(a[0]) or decoder(*a))
                 for m in msgs]
        assert calls == []
        last_det = [m for m in msgs2 if m.topic == DETS][-1]
        det = conv.to_detections(last_det.decode(), last_det.msgtype)
        assert calls == [DETS] and len(det) == 1
        with pytest.raises(LogError, match="no topic /nope"):
            list(log.messages(["/nope"]))


def test_several_ros1_bags_merge_in_time_order(tmp_path: Path) -> None:
    a, b = tmp_path / "a.bag", tmp_path / "b.bag"
    with LogWriter(a, "ros1") as w:
        for k in range(0, 10, 2):
            w.write_pose("/p", PoseStamped(float(k), np.array([k, 0, 0.0]), np.array([0, 0, 0, 1.0])))
    with LogWriter(b, "ros1") as w:
        for k in range(1, 10, 2):
            w.write_pose("/p", PoseStamped(float(k), np.array([k, 0, 0.0]), np.array([0, 0, 0, 1.0])))
    with open_log([b, a]) as log:
        assert log.paths == [b, a] and log.topics["/p"].count == 10 and log.duration == pytest.approx(9.0)
        xs = [conv.to_pose(m.decode(), m.msgtype).position[0] for m in log.messages()]
    assert xs == list(range(10))


def test_messages_written_out_of_order_come_back_sorted(tmp_path: Path) -> None:
    for fmt in ("ros1", "ros2-sqlite3", "ros2-mcap"):
        out = tmp_path / f"u_{fmt}{'.bag' if fmt == 'ros1' else ''}"
        with LogWriter(out, fmt) as w:
            for k in (5, 1, 4, 2, 3):
                w.write_pose("/p", PoseStamped(float(k), np.array([k, 0, 0.0]), np.array([0, 0, 0, 1.0])))
        with open_log(out) as log:
            assert [m.log_time for m in log.messages()] == [1.0, 2.0, 3.0, 4.0, 5.0], fmt


@pytest.mark.parametrize("fmt", ["ros1", "ros2-sqlite3", "ros2-mcap", "mcap"])
def test_writer_is_deterministic(tmp_path: Path, fmt: str) -> None:
    def contents(p: Path) -> dict[str, bytes]:
        if p.is_file():
            return {"": p.read_bytes()}
        return {f.name: f.read_bytes() for f in sorted(p.iterdir())}

    one = write_flight(tmp_path / "a" / "flight", fmt, n=2, compressed=True)
    two = write_flight(tmp_path / "b" / "flight", fmt, n=2, compressed=True)
    c1, c2 = contents(one), contents(two)
    assert c1 == c2
    if one.is_dir():  # the storage file carries the final name, not the temporary one
        assert sorted(c1) == sorted(["metadata.yaml", "flight.db3" if fmt == "ros2-sqlite3" else "flight.mcap"])


def test_writer_replaces_existing_log_and_leaves_nothing_on_error(tmp_path: Path) -> None:
    out = tmp_path / "bag"
    write_flight(out, "ros2-mcap", n=1)
    write_flight(out, "ros2-mcap", n=2)  # replaces the folder
    with open_log(out) as log:
        assert log.topics[COLOR].count == 2
    with pytest.raises(RuntimeError, match="boom"), LogWriter(tmp_path / "x.bag", "ros1") as w:
        w.write_pose("/p", PoseStamped(1.0, np.zeros(3), np.array([0, 0, 0, 1.0])))
        raise RuntimeError("boom")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]


def test_writer_rejects_bad_format_and_unwritable_folder(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="format"):
        LogWriter(tmp_path / "a", "ros3")
    not_a_folder = tmp_path / "file"
    not_a_folder.write_text("x")
    with pytest.raises(OutputError), LogWriter(not_a_folder / "x.bag", "ros1") as w:
        w.write_pose("/p", PoseStamped(1.0, np.zeros(3), np.array([0, 0, 0, 1.0])))


def test_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="no such file") as err:
        open_log(tmp_path / "missing.bag")
    assert "missing.bag" in str(err.value)
    empty = tmp_path / "empty.bag"
    empty.write_bytes(b"")
    with pytest.raises(LogError, match="empty"):
        open_log(empty)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello world, not a log" * 10)
    with pytest.raises(LogError, match="not a ROS bag"):
        open_log(junk)
    with pytest.raises(LogError, match="without metadata.yaml"):
        open_log(tmp_path)


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_truncated_log_is_a_log_error(tmp_path: Path, fmt: str) -> None:
    """Cut before any message: one LogError; cut later: the messages before the cut, with a warning
    (docs/reliability.md; tests/test_reliability_salvage.py has the details)."""
    path = write_flight(tmp_path / "f", fmt, n=3)
    data = path.read_bytes()
    cut = tmp_path / f"cut{path.suffix}"
    cut.write_bytes(data[:40])
    with pytest.raises(LogError) as err:
        with open_log(cut) as log:
            list(log.messages())
    assert str(cut) in str(err.value) and "\n" not in str(err.value)
    cut.write_bytes(data[: len(data) // 2])
    with pytest.warns(LogWarning, match="lost"), open_log(cut) as log:
        n = len(list(log.messages()))
    assert 0 < n < sum(flight_counts(3).values())


def test_corrupt_chunk_is_a_log_error_not_a_crash(tmp_path: Path) -> None:
    path = write_flight(tmp_path / "f", "ros1", n=3)
    data = bytearray(path.read_bytes())
    mid = len(data) // 2
    data[mid: mid + 64] = b"\xff" * 64
    bad = tmp_path / "bad.bag"
    bad.write_bytes(bytes(data))
    try:
        with open_log(bad) as log:
            for m in log.messages():
                try:
                    m.decode()
                except BadMessage:
                    pass
    except LogError as exc:
        assert str(bad) in str(exc)


def test_unsupported_serialization_is_refused(tmp_path: Path) -> None:
    out = write_flight(tmp_path / "f", "ros2-mcap", n=1)
    meta = out / "metadata.yaml"
    meta.write_text(meta.read_text().replace("serialization_format: cdr", "serialization_format: wrong_format"))
    with pytest.raises(LogError, match="wrong_format"):
        open_log(out)


def test_bare_db3_without_metadata_reads(tmp_path: Path) -> None:
    out = write_flight(tmp_path / "f", "ros2-sqlite3", n=2)
    db3 = next(out.glob("*.db3"))
    bare = tmp_path / "bare.db3"
    db3.rename(bare)
    with open_log(bare) as log:
        assert log.storage == "ros2-sqlite3" and log.topics[COLOR].count == 2
        img = conv.to_image(next(iter(log.messages([COLOR]))).decode(), "sensor_msgs/msg/Image")
    np.testing.assert_array_equal(img.pixels, colour_frame(0))


def test_index_promising_more_than_the_data_is_said(tmp_path: Path) -> None:
    out = write_flight(tmp_path / "f", "ros2-sqlite3", n=2)
    import sqlite3

    db = sqlite3.connect(next(out.glob("*.db3")))
    db.execute("DELETE FROM messages")
    db.commit()
    db.close()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with open_log(out) as log:
            assert log.message_count == 0 and any("index says" in w for w in log.warnings)
    assert any(issubclass(w.category, LogWarning) for w in caught)


def test_json_mcap_without_ros2_profile_through_mcap_library(tmp_path: Path) -> None:
    from mcap.writer import Writer

    path = tmp_path / "plain.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="test")
        sid = w.register_schema(name="Point", encoding="jsonschema", data=b'{"type":"object"}')
        cid = w.register_channel(topic="/pt", message_encoding="json", schema_id=sid)
        for k in (3, 1, 2):
            w.add_message(channel_id=cid, log_time=k * 10**9, publish_time=k * 10**9, data=json.dumps({"x": k}).encode())
        w.finish()
    with open_log(path) as log:
        assert log.storage == "mcap" and log.topics["/pt"].count == 3 and log.duration == pytest.approx(2.0)
        assert [m.decode()["x"] for m in log.messages()] == [1, 2, 3]


def test_metadata_yaml_means_its_folder_and_folders_of_files_get_a_hint(tmp_path: Path) -> None:
    out = write_flight(tmp_path / "bag", "ros2-mcap", n=1)
    with open_log(out / "metadata.yaml") as log:
        assert log.paths == [out] and log.topics[COLOR].count == 1
    loose = tmp_path / "loose"
    loose.mkdir()
    (loose / "x.db3").write_bytes(b"")
    with pytest.raises(LogError, match=r"give the file\(s\) inside instead \(x.db3\)"):
        open_log(loose)
    with pytest.raises(LogError, match="only ROS 1 bags can be merged"):
        open_log([out, out])


def test_early_break_releases_the_files(tmp_path: Path) -> None:
    for fmt in ("ros1", "mcap"):
        path = write_flight(tmp_path / f"f{fmt}", fmt, n=3)
        with open_log(path) as log:
            for m in log.messages():
                m.decode()
                break
            # a second pass after abandoning the first still reads everything, in order
            assert len(list(log.messages())) == log.message_count
        with pytest.raises(LogError, match="closed"):
            list(log.messages())


def test_plain_mcap_without_summary_and_with_an_undecodable_encoding(tmp_path: Path) -> None:
    from mcap.writer import IndexType, Writer

    path = tmp_path / "nosummary.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh, use_statistics=False, use_summary_offsets=False, index_types=IndexType.NONE, repeat_channels=False,
                   repeat_schemas=False)
        w.start(profile="", library="test")
        js = w.register_channel(topic="/j", message_encoding="json", schema_id=0)
        pb = w.register_channel(topic="/p", message_encoding="protobuf",
                                schema_id=w.register_schema(name="pkg.Msg", encoding="protobuf", data=b"x"))
        for k in range(4):
            w.add_message(channel_id=js, log_time=(10 + k) * 10**9, publish_time=0, data=b'{"k": %d}' % k)
        w.add_message(channel_id=pb, log_time=11 * 10**9 + 5, publish_time=0, data=b"\x08\x01")
        w.finish()
    with open_log(path) as log:
        assert log.storage == "mcap" and {n: t.count for n, t in log.topics.items()} == {"/j": 4, "/p": 1}
        assert log.topics["/j"].definition_available and not log.topics["/p"].definition_available
        assert log.start == 10.0 and log.end == 13.0
        msgs = list(log.messages())
        assert [m.topic for m in msgs] == ["/j", "/j", "/p", "/j", "/j"]
        with pytest.raises(LogError, match="protobuf"):
            msgs[2].decode()
        assert msgs[3].decode() == {"k": 2}


@pytest.mark.parametrize(("fmt", "compression"), [("ros1", "bz2"), ("ros1", "lz4"), ("ros2-mcap", "zstd"),
                                                  ("mcap", "zstd"), ("ros2-sqlite3", "zstd")])
def test_compressed_logs_round_trip(tmp_path: Path, fmt: str, compression: str) -> None:
    path = write_flight(tmp_path / "z", fmt, n=3, compression=compression)
    data = b"".join(f.read_bytes() for f in ([path] if path.is_file() else sorted(path.iterdir())))
    marker = {"ros1": f"compression={compression}".encode(), "ros2-sqlite3": b"compression_mode: message"}
    assert marker.get(fmt, b"zstd") in data
    with open_log(path) as log:
        assert {n: t.count for n, t in log.topics.items()} == flight_counts(3)
        times = [m.log_time for m in log.messages()]
        colours = [conv.to_image(m.decode(), m.msgtype) for m in log.messages([COLOR])]
    assert times == sorted(times)
    for i, c in enumerate(colours):
        np.testing.assert_array_equal(c.pixels, colour_frame(i))
    with pytest.raises(ValueError, match="not available"):
        LogWriter(tmp_path / "bad.bag", "ros1", compression="zstd")
