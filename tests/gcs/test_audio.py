"""The music panel's server side: what the page is told, and when."""

from __future__ import annotations

import re

from choreography.showfile import Music
from gcs.audio import AudioPanel


class _Handle:
    def __init__(self, content="", value=True):
        self.content, self.value = content, value


class _Gui:
    def __init__(self):
        self.html: list[_Handle] = []
        self.boxes: list[_Handle] = []

    def add_html(self, content):
        self.html.append(_Handle(content))
        return self.html[-1]

    def add_checkbox(self, label, value):
        self.boxes.append(_Handle(value=value))
        return self.boxes[-1]


def _state(panel) -> dict:
    return dict(re.findall(r"data-(\w+)='([^']*)'", panel.h_state.content))


def test_panel_carries_the_audio_and_tells_the_page_the_audio_time():
    gui = _Gui()
    p = AudioPanel(gui, Music("a.wav", -2.0, b"RIFFxxxx", "audio/wav"))
    assert "data:audio/wav;base64,UklGRnh4eHg=" in gui.html[0].content and "onerror=" in gui.html[0].content
    p.update(10.0, False, 1.0, 0.0)
    s = _state(p)
    assert s["t"] == "12.000" and s["running"] == "0"            # offset -2: the show starts 2 s into the music
    seq = s["seq"]
    p.update(10.0, False, 1.0, 1.0)                             # nothing changed: nothing sent
    assert _state(p)["seq"] == seq
    p.update(10.0, True, 4.0, 2.0)
    s = _state(p)
    assert s["running"] == "1" and s["rate"] == "4" and s["seq"] != seq
    p.update(10.4, True, 4.0, 2.1)                              # running: every redraw goes out
    assert _state(p)["t"] == "12.400"
    p.h_on.value = False
    p.update(10.8, True, 4.0, 2.2)
    assert _state(p)["on"] == "0"
