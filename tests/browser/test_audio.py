"""Music in the browser: the preview's audio follows the timeline (play, speed, scrub) in headless Chromium."""

from __future__ import annotations

import wave

import pytest

from choreography.compile import compile_show
from choreography.source import parse_show
from gcs.preview import Preview
from tests.browser.conftest import ARGS, CHROMIUM, free_port, serving, wait
from tests.conftest import SIMPLE_FORMATIONS


@pytest.fixture(scope="module")
def audio_browser():
    """Chromium allowed to play sound without a click (a person clicks; a test cannot)."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True,
                               args=ARGS + ["--autoplay-policy=no-user-gesture-required"])
        yield b
        b.close()


def _state(page) -> dict:
    # The page's own loop publishes what it aimed at in window.__nsAudio.
    return page.evaluate("() => { const a = document.getElementById('ns-audio'), st = window.__nsAudio;"
                         " return a && st && st.want !== undefined ? {audio: a.currentTime, paused: a.paused,"
                         " rate: a.playbackRate, want: st.want} : null; }")


def test_preview_music_follows_the_timeline(audio_browser, write_show, tmp_path):
    rate = 8000
    with wave.open(str(tmp_path / "beat.wav"), "wb") as wf:
        wf.setnchannels(1), wf.setsampwidth(1), wf.setframerate(rate)
        wf.writeframes(bytes((128 + (40 if (i // 400) % 2 else -40)) for i in range(rate * 60)))
    src = write_show('[music]\nfile = "beat.wav"\noffset = 2.0\n\n[[cue]]\nname = "go"\nat = 20\n\n' + SIMPLE_FORMATIONS)
    show = compile_show(parse_show(src))
    port = free_port()
    pv = Preview(show, port=port)
    pv.h_play.value = False
    pv.h_time.value = 12.0
    with serving(pv.run):
        page = audio_browser.new_page()
        page.goto(f"http://127.0.0.1:{port}")
        page.wait_for_selector("#ns-audio", state="attached", timeout=20000)
        # Paused: the audio waits at the show time minus the offset.
        wait(lambda: (s := _state(page)) is not None and abs(s["audio"] - 10.0) < 0.06 and s["paused"], "audio at 10 s")
        # Playing at 2x: the audio plays at 2x and stays within the resync bound of the timeline.
        pv.h_speed.value = "2"
        pv.h_play.value = True
        wait(lambda: not (_state(page) or {"paused": True})["paused"], "audio playing")
        # The page converges on the timeline (its drift taken up within the resync bound), at about 2x.
        wait(lambda: (s := _state(page)) is not None and abs(s["audio"] - s["want"]) < 0.1,
             "audio on the page's show time")
        assert 1.9 <= _state(page)["rate"] <= 2.1
        # The page's time is the server's (a page started from its own zero would be 10 s off); a loaded
        # machine delays the page's clock by a few frames, so the check waits for it rather than reading once.
        wait(lambda: abs(_state(page)["want"] - (float(pv.h_time.value) - 2.0)) < 1.0, "page time on the server's")
        # Scrub: the music jumps with the slider.
        pv.h_play.value = False
        pv.h_time.value = 40.0
        wait(lambda: (s := _state(page)) is not None and abs(s["audio"] - 38.0) < 0.06 and s["paused"],
             "audio scrubbed to 38 s")
        # Before the music starts it is silent.
        pv.h_time.value = 1.0
        page.wait_for_timeout(500)
        pv.h_play.value = True
        page.wait_for_timeout(400)
        assert _state(page)["paused"] or float(pv.h_time.value) >= 2.0
        page.close()
