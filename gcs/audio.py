"""The show's music in the browser, following a show clock (the preview's timeline, the rehearsal's clock).

The server cannot play sound; the page can. The panel holds an `<audio>`
element with the music (a data URL, so nothing else is served) and a small
state element the server rewrites each redraw: the show time, whether the
show is running, the clock rate. A script in the page (started from the
panel's markup) keeps the audio on that time: it extrapolates the show time
between updates at the given rate, takes up small drifts by playing up to
5 % faster or slower, and seeks when the audio is more than `RESYNC_S` off,
so scrubbing the timeline moves the music with it and a late update does
not make it stutter. Audio before its start
(negative audio time) or past its end is silent. Browsers play only after
the user has interacted with the page (a click anywhere does); the panel
says so until it plays.

Only this module knows the page's side; the preview and the ground station
each call :meth:`AudioPanel.update` from their redraw.
"""

from __future__ import annotations

import base64
import html

from choreography.showfile import Music

RESYNC_S = 0.25
"""Seek when the audio is further than this from the show clock, s."""

_SCRIPT = """
(function () {
  if (window.__nsAudio) { return; }
  window.__nsAudio = { seq: -1, t: 0, at: 0 };
  setInterval(function () {
    var a = document.getElementById('ns-audio'), s = document.getElementById('ns-audio-state');
    var note = document.getElementById('ns-audio-note');
    if (!a || !s) { return; }
    var st = window.__nsAudio, seq = parseInt(s.dataset.seq, 10), now = performance.now() / 1000;
    if (seq !== st.seq) { st.seq = seq; st.t = parseFloat(s.dataset.t); st.at = now; }
    var rate = parseFloat(s.dataset.rate), running = s.dataset.running === '1', on = s.dataset.on === '1';
    var want = st.t + (running ? (now - st.at) * rate : 0);
    var dur = isFinite(a.duration) ? a.duration : Infinity;
    var audible = on && running && want >= 0 && want < dur && rate >= 0.25 && rate <= 8;
    if (!audible) {
      if (!a.paused) { a.pause(); }
      if (want >= 0 && want < dur && Math.abs(a.currentTime - want) > 0.05) { a.currentTime = want; }
    } else {
      var drift = want - a.currentTime;
      if (Math.abs(drift) > RESYNC) { a.currentTime = want; drift = 0; }
      // Small drifts are taken up by playing up to 5 % faster or slower, not by seeking (no clicks).
      a.playbackRate = rate * (1 + Math.max(-0.05, Math.min(0.05, 0.5 * drift)));
      if (a.paused) {
        a.play().then(function () { if (note) { note.textContent = ''; } })
          .catch(function () { if (note) { note.textContent = 'click the page to let it play sound'; } });
      }
    }
    st.audio = a.currentTime; st.want = want; st.playing = !a.paused; st.rate = a.playbackRate;
  }, 100);
})();
"""


class AudioPanel:
    """The music panel of a viser page.

    Args:
        gui: the viser GUI API to add the panel to.
        music: the show's music.
    """

    def __init__(self, gui, music: Music):
        self.music = music
        self._seq = 0
        self._last: tuple[float, bool, float, bool] | None = None
        self._sent_wall = 0.0
        src = f"data:{music.media_type};base64,{base64.b64encode(music.data).decode('ascii')}"
        script = html.escape(_SCRIPT.replace("RESYNC", repr(RESYNC_S)), quote=True)
        self.h_player = gui.add_html(
            f"<div><b>music</b> {html.escape(music.file_name)} (from show time {music.offset_s:+.2f} s) "
            f"<span id='ns-audio-note'></span>"
            f"<audio id='ns-audio' preload='auto' src='{src}'></audio>"
            # An image that cannot load runs the page's half of the panel (markup inserted into a page runs
            # no <script>, but an element's error handler runs).
            f"<img alt='' style='display:none' src='data:,' onerror=\"{script}\"></div>")
        self.h_on = gui.add_checkbox("music", True)
        self.h_state = gui.add_html(self._state_html(0.0, False, 1.0))

    def _state_html(self, show_t: float, running: bool, rate: float) -> str:
        audio_t = float(self.music.audio_time(show_t))
        return (f"<span id='ns-audio-state' data-seq='{self._seq}' data-t='{audio_t:.3f}' "
                f"data-running='{int(running)}' data-rate='{rate:g}' data-on='{int(bool(self.h_on.value))}'></span>")

    def update(self, show_t: float, running: bool, rate: float, wall_s: float) -> None:
        """Tell the page where the music should be.

        Args:
            show_t: show time now, s.
            running: the show clock is advancing (playing), not paused.
            rate: show seconds per wall second (the preview's speed, the rehearsal clock's).
            wall_s: monotonic wall time of this call, s (the caller's clock).
        """
        on = bool(self.h_on.value)
        last = self._last
        # While the show runs every redraw is sent (the page extrapolates only between them, so its lag is
        # one message's latency); paused, only changes are.
        if last is not None and not running and (show_t, running, rate, on) == last:
            return
        self._seq += 1
        self._last = (show_t, running, rate, on)
        self._sent_wall = wall_s
        self.h_state.content = self._state_html(show_t, running, rate)
