"""`nightshow preview`: play a compiled show in the browser with no fleet (paper 6.2's pre-flight 3-D display).

A timeline slider, play/pause and speed, the fleet as one batched point
cloud in its light colours, the planned paths, the geofence and the
validation summary the compiler stored; the show's music plays in step with
the timeline (scrubbing moves both; `gcs.audio`) and its cues are listed.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np

from choreography.showfile import Show

from .audio import AudioPanel
from .scene import box_segments as _box_segments


class Preview:
    """The preview page.

    Args:
        show: the compiled show.
        host: address to bind.
        port: port.
    """

    def __init__(self, show: Show, host: str = "127.0.0.1", port: int = 8080):
        import viser

        self.show = show
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        gui, scene = self.server.gui, self.server.scene
        zone = show.geofence.performance_m
        self.server.initial_camera.position = (0.0, -1.6 * zone[1], 0.8 * zone[2])
        self.server.initial_camera.look_at = (0.0, 0.0, 0.4 * zone[2])
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        v = show.validation
        gui.add_markdown(f"**{show.name}**: {show.n_drones} drones, {show.duration_s:.0f} s  \n"
                         f"validation {'PASSED' if v.passed else 'FAILED'}; closest "
                         f"{v.closest[0].distance_m:.2f} m (drones {v.closest[0].drone_a}-{v.closest[0].drone_b} at "
                         f"{v.closest[0].t_s:.1f} s)" if v.closest else f"**{show.name}**")
        self.h_time = gui.add_slider("show time (s)", 0.0, float(show.duration_s), 0.1, 0.0)
        self.h_play = gui.add_checkbox("play", True)
        self.h_speed = gui.add_dropdown("speed", ("0.5", "1", "2", "4", "8"), initial_value="2")
        self.h_info = gui.add_markdown("")
        scene.add_grid("ground", width=max(show.geofence.hard_m[:2]), height=max(show.geofence.hard_m[:2]),
                       cell_size=10.0)
        scene.add_line_segments("geofence", _box_segments(show.geofence.performance_m).astype(np.float32),
                                (60, 110, 220), thickness=2.0, thickness_units="screen")
        self.h_fleet = scene.add_point_cloud("fleet", show.home.astype(np.float32), (60, 60, 60), point_size=1.2,
                                             point_shape="circle")
        self.audio = AudioPanel(gui, show.music) if show.music is not None else None
        cues = "  \n".join(f"{c.t_s:7.2f} s  {c.name}" for c in show.cues)
        if cues:
            gui.add_markdown(f"**cues**  \n{cues}")

    def draw(self, t: float) -> None:
        """Show the fleet at show time t."""
        pos = np.array([tr.evaluate(t) for tr in self.show.trajectories], dtype=np.float32)
        col = np.array([lt.evaluate(t) for lt in self.show.lights]).clip(0, 255).astype(np.uint8)
        col[col.sum(axis=1) < 30] = 60
        self.h_fleet.points = pos
        self.h_fleet.colors = col
        phase = next((f.name for f in self.show.formations if f.at_s <= t <= f.at_s + f.hold_s), "")
        cue = next((c.name for c in reversed(self.show.cues) if c.t_s <= t), None)
        self.h_info.content = f"t = {t:.1f} s {phase}" + (f" (cue {cue})" if cue else "")

    async def run(self, stop: asyncio.Event) -> None:
        """Play until `stop` is set."""
        last = time.monotonic()
        try:
            while not stop.is_set():
                now = time.monotonic()
                t = float(self.h_time.value)
                if self.h_play.value:
                    t = (t + (now - last) * float(self.h_speed.value)) % max(self.show.duration_s, 1e-6)
                    self.h_time.value = t
                last = now
                self.draw(t)
                if self.audio is not None:
                    self.audio.update(t, bool(self.h_play.value), float(self.h_speed.value), now)
                await asyncio.sleep(0.1)
        finally:
            self.server.stop()
