"""A Rerun recording written to an ``.rrd`` file by pbrmap's own atomic writer.

Rerun's file sink (``RecordingStream.save``) writes from a thread of its own.
When the disk fills, that thread stops, and the next flush or disconnect
waits for it forever (rerun-sdk 0.41, ``FileSink::flush_blocking``: a replay
on a full disk that never exits, seen one run in five). So Rerun writes to a
named pipe instead, which never fails, and a thread of pbrmap's copies the
pipe into the file through :func:`~pbrcli.io.atomic.atomic_open`. A failed
write is remembered, the rest of the stream is read and dropped (so that
Rerun never blocks), and :meth:`RrdFile.close` raises
:class:`~pbrcli.errors.OutputError` naming the file, in the command's own
thread; nothing is left under the final name.

(Rerun's in-memory ``binary_stream`` was the other way: each read of it is
a whole stream with its own header and footer, and their concatenation
fails ``rerun rrd verify``; reading it once at the end would hold the whole
recording, images included, in memory.)
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import threading
import uuid
from pathlib import Path
from typing import IO, Any

#: Bytes taken from the pipe per read.
PUMP_CHUNK = 1 << 20


class RrdFile:
    """An open recording: log to :attr:`rec`, then :meth:`close` (or :meth:`abort`).

    As a context manager it closes on success and aborts on an exception.
    POSIX only (a named pipe).

    Parameters
    ----------
    path : Path
        The final file name; nothing appears under it until :meth:`close`.
    recording_id : str
        Turned into a stable UUID (the same name gives the same id, so that
        recordings of one replay open together in one scene).
    """

    def __init__(self, path: str | Path, recording_id: str) -> None:
        from pbrcli.io.atomic import atomic_open

        self.path = Path(path)
        self._opened = atomic_open(self.path, "wb")
        self._fh: IO[Any] = self._opened.__enter__()
        self._failure: BaseException | None = None
        self._streaming = False
        try:
            self._connect(recording_id)
        except BaseException as exc:
            self._opened.__exit__(type(exc), exc, exc.__traceback__)
            raise

    def _connect(self, recording_id: str) -> None:
        import rerun as rr

        self._pipe_dir = tempfile.mkdtemp(prefix="pbrmap-rrd-")
        pipe = os.path.join(self._pipe_dir, "stream")
        os.mkfifo(pipe, 0o600)
        # our own write end keeps the pipe open until close, so the pump sees no
        # end of file before Rerun has opened it, and Rerun's open never waits
        self._read_end = os.open(pipe, os.O_RDONLY | os.O_NONBLOCK)
        self._write_end = os.open(pipe, os.O_WRONLY)
        os.set_blocking(self._read_end, True)
        self._pump = threading.Thread(target=self._copy, name="pbrmap-rrd", daemon=True)
        self._pump.start()
        rid = str(uuid.uuid5(uuid.NAMESPACE_URL, f"pbrmap:{recording_id}"))
        self.rec = rr.RecordingStream("pbrmap", recording_id=rid, send_properties=False)
        # the built-in wall-clock timelines would make the file differ on every run
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        try:
            self.rec.save(pipe)
        finally:
            # Rerun opens the file in save() itself (its FileSink reports a failed
            # create from there), so the name can go at once: a killed replay leaves
            # no pipe behind in the temporary folder
            shutil.rmtree(self._pipe_dir, ignore_errors=True)
        self._streaming = True

    def _copy(self) -> None:
        """The pump: pipe to file until end of file; after a failed write, read and drop."""
        while True:
            data = os.read(self._read_end, PUMP_CHUNK)
            if not data:
                break
            if self._failure is None:
                try:
                    self._fh.write(data)
                except BaseException as exc:  # the pipe must be emptied whatever happened
                    self._failure = exc
        os.close(self._read_end)

    def _end_stream(self) -> None:
        """Flush and disconnect Rerun, close the pipe and wait for the pump."""
        if not self._streaming:
            return
        self._streaming = False
        try:
            self.rec.flush()
            self.rec.disconnect()
        finally:
            os.close(self._write_end)
            self._pump.join()

    def close(self) -> None:
        """Write everything logged and move the file to its final name (OutputError if a write failed)."""
        if not self._streaming:
            return
        try:
            self._end_stream()
        except BaseException as exc:
            self._opened.__exit__(type(exc), exc, exc.__traceback__)
            raise
        failure = self._failure
        if failure is not None:
            self._opened.__exit__(type(failure), failure, failure.__traceback__)  # OutputError for an OSError
            raise failure
        self._opened.__exit__(None, None, None)

    def abort(self) -> None:
        """Drop the recording: no file under the final name, the temporary one removed."""
        if not self._streaming:
            return
        with contextlib.suppress(Exception):
            self._end_stream()
        with contextlib.suppress(Exception):
            self._opened.__exit__(RuntimeError, RuntimeError("aborted"), None)

    def __enter__(self) -> RrdFile:
        return self

    def __exit__(self, kind: type[BaseException] | None, *_: object) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()
