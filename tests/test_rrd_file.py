"""RrdFile: Rerun's stream reaches the file through pbrmap's writer, and a failed write never hangs."""

from __future__ import annotations

import errno
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pbrcli.errors import OutputError
from pbrcli.io import atomic
from pbrcli.viz.rrd_file import RrdFile


def _log_a_lot(out: RrdFile, n: int = 300) -> None:
    import rerun as rr

    rng = np.random.default_rng(0)
    for i in range(n):
        out.rec.set_time("log_time", duration=float(i))
        # about 40 kB a message: the whole is far more than a pipe holds (64 kB)
        out.rec.log("world/points", rr.Points3D(rng.random((3000, 3), dtype=np.float32)))


def _read_back(path: Path) -> int:
    import rerun as rr

    return sum(chunk.num_rows for chunk in rr.chunk.RrdReader(path).stream()
               if str(chunk.entity_path) == "/world/points")


def test_a_recording_larger_than_the_pipe_is_written_whole(tmp_path: Path) -> None:
    path = tmp_path / "a.rrd"
    with RrdFile(path, "test") as out:
        _log_a_lot(out)
        assert not path.exists()  # nothing under the final name before close
    assert path.stat().st_size > 300 * 36_000
    assert _read_back(path) == 300
    assert not [p for p in tmp_path.iterdir() if atomic.is_temporary(p.name)]


def test_a_full_disk_is_an_output_error_at_close_and_leaves_nothing(tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "b.rrd"
    out = RrdFile(path, "test")
    real_write = out._fh.write
    written = [0]

    def write(data: Any) -> int:
        if written[0] > 200_000:
            raise OSError(errno.ENOSPC, "No space left on device")
        written[0] += len(data)
        return int(real_write(data))

    monkeypatch.setattr(out, "_fh", type("F", (), {"write": staticmethod(write)})())
    raised: list[BaseException] = []
    done = threading.Event()

    def close() -> None:
        try:
            _log_a_lot(out)
            out.close()
        except BaseException as exc:
            raised.append(exc)
        finally:
            done.set()

    # in a thread, so that a hang fails the test instead of stopping it
    threading.Thread(target=close, daemon=True).start()
    assert done.wait(60), "the recording hung after a failed write"
    assert len(raised) == 1 and isinstance(raised[0], OutputError), raised
    assert str(path) in str(raised[0]) and "no space left" in str(raised[0])
    assert not path.exists()
    assert not [p for p in tmp_path.iterdir() if atomic.is_temporary(p.name)]


def test_abort_leaves_nothing(tmp_path: Path) -> None:
    path = tmp_path / "c.rrd"
    with pytest.raises(RuntimeError), RrdFile(path, "test") as out:
        _log_a_lot(out, 20)
        raise RuntimeError("the replay failed")
    assert list(tmp_path.iterdir()) == []


def test_the_pipe_is_gone_once_rerun_holds_it(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A replay killed mid-way (SIGKILL runs no clean-up) must leave no pipe in the temporary folder."""
    import tempfile

    pipes = tmp_path / "tmp"
    pipes.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(pipes))
    path = tmp_path / "d.rrd"
    with RrdFile(path, "test") as out:
        assert list(pipes.iterdir()) == []
        _log_a_lot(out, 20)
    assert _read_back(path) == 20
