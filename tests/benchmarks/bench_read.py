"""Benchmark of log reading: open_log + messages + decode + to_image against a plain read of the same bytes.

Writes a log of 640x480 frames (rgb8 colour and 16UC1 depth, as a RealSense
records them) in each format, then, on a warm page cache, times

(a) a plain sequential read of the log's files in 8 MiB blocks (the floor:
    what any reader must at least do), and
(b) ``open_log`` -> ``messages()`` -> ``decode()`` -> ``to_image`` for every
    frame (what replay and reconstruction do),

and prints both in MB/s (of log bytes) and their ratio, in wall-clock and
CPU time, best of 5 interleaved runs. Nothing about time is asserted. Run
with ``make bench`` or ``python tests/benchmarks/bench_read.py [FRAMES]``.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pbrcli.data import Image
from pbrcli.io.logs import open_log
from pbrcli.io.messages import to_image
from pbrcli.io.writer import LogWriter

W, H = 640, 480


def write_log(path: Path, fmt: str, frames: int) -> Path:
    """``frames`` rgb8 colour + ``frames`` 16UC1 depth images at 30 Hz."""
    rng = np.random.default_rng(0)
    colour = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 8.0, (H, W)).astype(np.float32)
    with LogWriter(path, fmt) as w:
        for i in range(frames):
            t = 1000.0 + i / 30.0
            w.write_image("/camera/color/image_raw", Image(t, colour))
            w.write_image("/camera/depth/image_raw", Image(t, depth, is_depth=True))
    return path


def files_of(path: Path) -> list[Path]:
    return sorted(f for f in path.rglob("*") if f.is_file()) if path.is_dir() else [path]


def plain_read(path: Path) -> int:
    """Read every byte of the log's files sequentially; returns the byte count."""
    n = 0
    for f in files_of(path):
        with open(f, "rb", buffering=0) as fh:
            while block := fh.read(8 << 20):
                n += len(block)
    return n


def decode_read(path: Path) -> int:
    """Stream and deserialize every message (what the issue measures); returns the message count."""
    n = 0
    with open_log(path) as log:
        for m in log.messages():
            n += m.decode() is not None
    return n


def full_read(path: Path) -> int:
    """Stream, deserialize and convert every image; returns the number of images."""
    n = 0
    with open_log(path) as log:
        for m in log.messages():
            img = to_image(m.decode(), m.msgtype)
            n += img.width > 0
    return n


def timed(fn: Callable[[Path], int], path: Path) -> tuple[float, float]:
    """Wall-clock and CPU (user + system) seconds of one call."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn(path)
    return time.perf_counter() - w0, time.process_time() - c0


def run(frames: int = 300, repeats: int = 5) -> list[dict[str, float | str]]:
    """Measure every format; one row per format with MB/s (wall and CPU) and ratios.

    Plain and full reads are interleaved and the best of ``repeats`` is kept
    for each, so a load change on a shared machine hits both alike. CPU time
    is reported beside wall-clock time because on a machine shared with
    other jobs it is the steadier of the two.
    """
    rows: list[dict[str, float | str]] = []
    with tempfile.TemporaryDirectory(dir=os.environ.get("PBRMAP_BENCH_DIR")) as tmp:
        for fmt, name in (("ros1", "bench.bag"), ("ros2-mcap", "bench_mcap"), ("ros2-sqlite3", "bench_db3")):
            path = write_log(Path(tmp) / name, fmt, frames)
            mb = sum(f.stat().st_size for f in files_of(path)) / 1e6
            plain_read(path)  # warm the page cache
            assert full_read(path) == 2 * frames
            best = {"plain": [float("inf")] * 2, "decode": [float("inf")] * 2, "full": [float("inf")] * 2}
            for _ in range(repeats):
                for key, fn in (("plain", plain_read), ("decode", decode_read), ("full", full_read)):
                    best[key] = [min(x, y) for x, y in zip(best[key], timed(fn, path), strict=True)]
            (pw, pc), (dw, dc), (fw, fc) = best["plain"], best["decode"], best["full"]
            rows.append({"format": fmt, "MB": mb, "plain_wall": mb / pw, "full_wall": mb / fw, "ratio_wall": pw / fw,
                         "decode_wall": mb / dw, "ratio_decode_wall": pw / dw,
                         "plain_cpu": mb / pc, "full_cpu": mb / fc, "ratio_cpu": pc / fc})
            print(f"{fmt:<13} {mb:6.1f} MB | wall: plain {mb / pw:6.0f} MB/s, read+deserialize {mb / dw:6.0f} MB/s "
                  f"({pw / dw:5.1%}), + convert to numpy {mb / fw:6.0f} MB/s ({pw / fw:5.1%}) | CPU ratios "
                  f"{pc / dc:5.1%} / {pc / fc:5.1%}")
            for f in files_of(path):
                f.unlink()
    return rows


def test_bench_read() -> None:
    frames = int(os.environ.get("PBRMAP_BENCH_FRAMES", "300"))
    print(f"\nlog reading: {frames} rgb8 + {frames} 16UC1 frames of {W}x{H}, best of 5, warm cache; "
          "read+deserialize = open_log + messages + decode; + convert = ... + to_image")
    run(frames)


if __name__ == "__main__":
    test_bench_read() if len(sys.argv) < 2 else run(int(sys.argv[1]))
