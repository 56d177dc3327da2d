"""The HTML validation report in a real headless Chromium: every image renders."""

from __future__ import annotations

import subprocess
import sys

from tests.conftest import ROOT


def test_report_renders_with_no_missing_images(browser, artifacts, tmp_path, singapore16_file):
    page_path = tmp_path / "report.html"
    res = subprocess.run([sys.executable, "-m", "choreography.cli", "report", str(singapore16_file), "-o",
                          str(page_path)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    page = browser.new_page(viewport={"width": 1200, "height": 900})
    page.goto(page_path.as_uri())
    page.wait_for_load_state("load")
    images = page.evaluate("Array.from(document.images).map(i => [i.complete, i.naturalWidth, i.naturalHeight])")
    assert len(images) >= 6
    assert all(ok and w > 100 and h > 50 for ok, w, h in images), images
    assert "PASSED" in page.inner_text(".verdict")
    assert page.locator("h2").count() >= 7
    page.screenshot(path=str(artifacts / "report.png"), full_page=True)
    page.close()
    assert (artifacts / "report.png").stat().st_size > 50_000
