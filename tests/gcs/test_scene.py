"""The 3-D view sends only what changed: positions to the centimetre, colours, the halo's drones, the selection."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from gcs.fleet import GREEN, RED
from gcs.plan import FleetPlan
from gcs.scene import FleetScene


class Handle:
    """A scene node that records every property assigned to it after it was made."""

    def __init__(self, log, name):
        object.__setattr__(self, "_log", log)
        object.__setattr__(self, "_name", name)

    def __setattr__(self, key, value):
        self._log.append((self._name, key))
        object.__setattr__(self, key, value)

    def on_click(self, fn):
        return fn


class Scene:
    def __init__(self):
        self.log: list[tuple[str, str]] = []

    def __getattr__(self, method):
        assert method.startswith("add_")
        return lambda name, *a, **k: Handle(self.log, name)


def scene(show):
    server = SimpleNamespace(scene=Scene(), initial_camera=SimpleNamespace())
    return FleetScene(server, show, FleetPlan(show), lambda n: None), server.scene.log


def snap(p, colour):
    return SimpleNamespace(drone=np.arange(1, len(p) + 1), p=np.asarray(p, float), colour=np.asarray(colour))


def test_an_unchanged_fleet_sends_nothing_and_a_move_sends_the_positions_once(singapore16):
    view, log = scene(singapore16)
    p = singapore16.home + np.array([0.0, 0.0, 10.0])
    lights = np.full((16, 3), 200, np.uint8)
    colour = np.full(16, GREEN)
    view.draw(snap(p, colour), lights)
    assert {"batched_positions", "points", "batched_colors", "colors", "visible"} <= {k for _, k in log}
    log.clear()
    view.draw(snap(p, colour), lights)
    assert log == []                                            # the same fleet: not one assignment
    view.draw(snap(p + 0.004, colour), lights)
    assert log == []                                            # under a centimetre: nothing either
    view.draw(snap(p + np.array([0.0, 0.05, 0.0]), colour), lights)
    assert sorted(log) == [("fleet", "batched_positions"), ("lights", "points")]
    log.clear()
    moved = p + np.array([0.0, 0.05, 0.0])
    other = lights.copy()
    other[3] = (255, 0, 0)
    view.draw(snap(moved, colour), other)
    assert sorted(log) == [("fleet", "batched_colors"), ("lights", "colors")]
    log.clear()
    # A precaution: the halo goes to that drone, once, and goes away with it.
    red = colour.copy()
    red[5] = RED
    view.draw(snap(moved, red), other)
    assert ("halo", "batched_positions") in log and ("halo", "visible") in log
    assert np.allclose(view.h_halo.batched_positions, moved[5:6], atol=0.006)
    log.clear()
    view.draw(snap(moved, red), other)
    assert log == []
    view.draw(snap(moved, colour), other)
    assert log == [("halo", "visible")] and view.h_halo.visible is False


def test_the_selected_drone_s_ring_and_label_move_as_one_frame(singapore16):
    view, log = scene(singapore16)
    p = singapore16.home + np.array([0.0, 0.0, 10.0])
    lights = np.full((16, 3), 200, np.uint8)
    colour = np.full(16, GREEN)
    view.draw(snap(p, colour), lights)
    view.select(4)
    log.clear()
    view.draw(snap(p, colour), lights)
    assert sorted(log) == [("pick", "position"), ("pick", "visible")]
    assert np.allclose(view.h_pick.position, p[3], atol=0.006) and view.h_pick.visible is True
    log.clear()
    view.draw(snap(p, colour), lights)
    assert log == []
    q = p.copy()
    q[3] += (1.0, 0.0, 0.0)
    view.draw(snap(q, colour), lights)
    assert ("pick", "position") in log and np.allclose(view.h_pick.position, q[3], atol=0.006)
    log.clear()
    view.select(None)
    assert ("pick", "visible") in log and view.h_pick.visible is False
