"""Run every benchmark of the project and write their figures into docs/performance.md.

``make bench`` calls this. Each ``bench_*.py`` runs in its own pytest
process, so that its peak memory (the child's maximum resident set size, from
``os.wait4``) is its own; the figures are the lines the benchmark prints. The
table goes between the markers ``<!-- bench:begin -->`` and
``<!-- bench:end -->`` of the performance page, with the machine it ran on;
the rest of the page (the discussion of each figure) is left as it is.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"
_NOISE = re.compile(r"^(=+|-+|\.+|platform |rootdir|configfile|plugins|collected|cachedir|benchmark:|"
                    r"tests/benchmarks/|PASSED|SKIPPED|FAILED|\d+ (passed|failed|skipped)|.*warnings? summary|"
                    r"\s*/.*Warning|\s+@pytest|\s+warnings\.warn|-- Docs|"
                    r"[IWE]\d{8} [\d:.]+ +\d+ \S+:\d+\])")  # the last: glog lines of pycolmap


def machine() -> str:
    """One line naming the machine: CPU model, cores, memory, Python."""
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kb / 2**20:.0f} GiB"
    except (OSError, ValueError, IndexError):
        pass
    return f"{cpu}, {os.cpu_count()} cores{mem}, Python {platform.python_version()}, {platform.system()}"


def run_one(path: Path) -> tuple[int, float, float, list[str]]:
    """(exit status, wall seconds, peak RSS MiB, printed figure lines) of one benchmark file."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider", str(path)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.stdout is not None
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    lines = [ln.rstrip() for ln in out.splitlines() if ln.strip() and not _NOISE.match(ln)]
    return proc.returncode, wall, usage.ru_maxrss / 1024.0, lines


def table(results: list[tuple[str, int, float, float, list[str]]]) -> str:
    """The Markdown block written between the markers."""
    load = os.getloadavg()[0]
    rows = [BEGIN, "", f"Latest `make bench`: {dt.date.today().isoformat()}, on {machine()} "
            f"(load average at the end {load:.1f}). Reproduce with `make bench`.", "",
            "| benchmark | figures (as printed) | wall | peak memory |", "| --- | --- | --- | --- |"]
    for name, code, wall, rss, lines in results:
        figures = "<br>".join(ln.replace("|", "\\|") for ln in lines) or "(no figures printed)"
        if code != 0:
            figures = f"**failed (exit {code})**<br>{figures}"
        rows.append(f"| `{name}` | <code>{figures}</code> | {wall:.1f} s | {rss:.0f} MiB |")
    rows += ["", END]
    return "\n".join(rows)


def write(page: Path, block: str) -> None:
    """Replace the block between the markers (or put it first) and write the page atomically."""
    text = page.read_text(encoding="utf-8") if page.exists() else "# Performance\n"
    if BEGIN in text and END in text:
        text = text[: text.index(BEGIN)] + block + text[text.index(END) + len(END):]
    else:
        head, _, rest = text.partition("\n")
        text = f"{head}\n\n{block}\n{rest}"
    tmp = page.with_suffix(".md.tmp-pbrmap")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, page)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", type=Path, default=None, help="performance page to update")
    parser.add_argument("only", nargs="*", help="benchmark files to run (default: all)")
    args = parser.parse_args()
    files = [Path(f) for f in args.only] or sorted(HERE.glob("bench_*.py"))
    results = []
    for f in files:
        print(f"running {f.name} ...", flush=True)
        code, wall, rss, lines = run_one(f.resolve())
        for ln in lines:
            print("   ", ln)
        print(f"    -> exit {code}, {wall:.1f} s, peak {rss:.0f} MiB", flush=True)
        results.append((f.stem, code, wall, rss, lines))
    block = table(results)
    if args.write:
        write(args.write, block)
        print(f"written: {args.write}")
    return 1 if any(r[1] != 0 for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
