"""Benchmark: `pbrmap report` on a RUN with 7 synthetic PBRs (1.5 cm dense clouds).

Prints wall-clock seconds of the whole report with each surface method side by
side in one run, and the split between analysis and figures. Never asserts a
timing. Run with `make bench` (or pytest tests/benchmarks/bench_report.py -s).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from report_run import SEVEN, make_run  # noqa: E402

from pbrcli.config import Config  # noqa: E402
from pbrcli.report import build  # noqa: E402
from pbrcli.report.inputs import read_run  # noqa: E402


def test_report_seven_pbrs(tmp_path: Path) -> None:
    run = make_run(tmp_path / "run", SEVEN)
    timings: dict[str, float] = {}
    for surface in ("convex_hull", "poisson"):
        t0 = time.perf_counter()
        summary = build.build_report(run, surface=surface)
        timings[surface] = time.perf_counter() - t0
        assert summary.n_analysed == 7
    from pbrcli.pipeline.run_folder import load_run

    data = read_run(load_run(run))
    t0 = time.perf_counter()
    results = [build.analyse_target(t, Config(), "poisson")[0] for t in data.targets if t.is_pbr]
    t_analysis = time.perf_counter() - t0
    t0 = time.perf_counter()
    for t, r in zip([t for t in data.targets if t.is_pbr], results, strict=True):
        build._figures(t, r, data, float(data.info["end"]))
    t_figures = time.perf_counter() - t0
    n_points = sum(r.n_points for r in results if r is not None)
    size = (run / "report" / "index.html").stat().st_size
    print(f"\nreport, 7 PBRs ({n_points} analysed points in all):")
    print(f"  whole report, convex hull surface: {timings['convex_hull']:.2f} s")
    print(f"  whole report, Poisson surface:     {timings['poisson']:.2f} s "
          f"(ratio {timings['poisson'] / timings['convex_hull']:.2f})")
    print(f"  of which analysis (Poisson) {t_analysis:.2f} s, per-PBR figures {t_figures:.2f} s")
    print(f"  index.html {size / 1e6:.2f} MB")
