"""`nightshow preview` in headless Chromium: timeline, play control, validation summary; the open-preview note."""

from __future__ import annotations

import time

from gcs._commands import _note_open_preview
from gcs.preview import Preview
from tests.browser.conftest import free_port, serving


def test_preview_plays_the_show(browser, artifacts, singapore16):
    show = singapore16
    port = free_port()
    pv = Preview(show, port=port)
    with serving(pv.run):
        page = browser.new_page(viewport={"width": 1300, "height": 900})
        page.goto(f"http://127.0.0.1:{port}")
        page.wait_for_selector("text=validation PASSED", timeout=20000)
        assert page.get_by_text("show time (s)").count() >= 1
        t0 = float(pv.h_time.value)
        deadline = time.monotonic() + 5
        while float(pv.h_time.value) == t0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert float(pv.h_time.value) != t0                 # playing
        pv.h_time.value = 45.0                               # the Ferris wheel, lit red
        pv.h_play.value = False
        time.sleep(0.3)
        assert (pv.h_fleet.colors[:, 0] > 200).all()
        page.wait_for_timeout(1500)
        page.screenshot(path=str(artifacts / "preview.png"))
        page.close()


def test_a_preview_beyond_loopback_says_it_is_open(capsys):
    # The preview has no commands and no token; the dashboard's gate is tested in tests/gcs/test_access.py.
    _note_open_preview("127.0.0.1", 8080)
    assert capsys.readouterr().err == ""
    _note_open_preview("0.0.0.0", 8080)
    assert "anyone who can reach 0.0.0.0:8080 can watch it (it has no commands)" in capsys.readouterr().err
