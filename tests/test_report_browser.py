"""The report opened in a real browser: headless Chromium loads index.html from disk."""

from __future__ import annotations

from pathlib import Path

import pytest
from chromium_cdp import Chromium, chromium_binary
from report_run import SEVEN, make_run

from pbrcli.report.build import build_report

FIGURES_JS = """JSON.stringify([...document.querySelectorAll('img, svg')].map(e => {
  const r = e.getBoundingClientRect();
  return {tag: e.tagName, w: r.width, h: r.height, natural: e.naturalWidth === undefined ? -1 : e.naturalWidth,
          complete: e.complete === undefined ? true : e.complete, alt: e.getAttribute('alt') || ''};
}))"""


@pytest.mark.browser
@pytest.mark.slow
def test_report_loads_in_chromium_without_errors(tmp_path: Path, test_output: Path) -> None:
    binary = chromium_binary()
    if binary is None:
        pytest.skip("chromium is not installed (make browser)")
    import json

    run = make_run(tmp_path / "run", SEVEN[:3])
    summary = build_report(run, surface="convex_hull")
    browser = Chromium(binary)
    try:
        page = browser.load(summary.index, FIGURES_JS)
    finally:
        browser.close()
    (test_output / "report_browser.png").write_bytes(page.screenshot)
    assert page.failed_requests == []
    assert page.console_errors == []
    # Only the page itself and its embedded data: no network, no other file.
    assert all(u.startswith(("file://", "data:")) for u in page.requested_urls), page.requested_urls
    figs = json.loads(page.evaluated)
    assert len(figs) >= 2 + 3 * 4  # site map, histogram, and four figures per analysed PBR
    for f in figs:
        assert f["w"] > 0 and f["h"] > 0, f
        assert f["complete"] and f["natural"] != 0, f  # every PNG decoded
    assert page.screenshot[:8] == b"\x89PNG\r\n\x1a\n" and len(page.screenshot) > 50_000
