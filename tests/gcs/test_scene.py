"""The 3-D view sends only what changed: positions to the centimetre, colours, the halo's drones, the selection;
a click's ray selects the drone nearest to it."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs.fleet import GREEN, RED
from gcs.plan import FleetPlan
from gcs.scene import PICK_RADIUS_M, PICK_SLACK_CM, FleetScene, ray_pick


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

    def on_click(self):
        return lambda fn: fn

    def __getattr__(self, method):
        assert method.startswith("add_")
        return lambda name, *a, **k: Handle(self.log, name)


def scene(show, on_select=lambda n: None):
    server = SimpleNamespace(scene=Scene(), initial_camera=SimpleNamespace())
    return FleetScene(server, show, FleetPlan(show), on_select), server.scene.log


def snap(p, colour):
    return SimpleNamespace(drone=np.arange(1, len(p) + 1), p=np.asarray(p, float), colour=np.asarray(colour))


def test_an_unchanged_fleet_sends_nothing_and_a_move_sends_the_positions_once(singapore16):
    view, log = scene(singapore16)
    p = singapore16.home + np.array([0.0, 0.0, 10.0])
    lights = np.full((16, 3), 200, np.uint8)
    colour = np.full(16, GREEN)
    view.draw(snap(p, colour), lights)
    assert {("lights", "points"), ("lights", "colors"), ("lights", "visible")} <= set(log)
    assert not any(name == "fleet" for name, _ in log)          # one node for the fleet: the lights
    log.clear()
    view.draw(snap(p, colour), lights)
    assert log == []                                            # the same fleet: not one assignment
    view.draw(snap(p + 0.004, colour), lights)
    assert log == []                                            # under a centimetre: nothing either
    view.draw(snap(p + np.array([0.0, 0.05, 0.0]), colour), lights)
    assert log == [("lights", "points")]                         # one message moves the whole fleet
    log.clear()
    moved = p + np.array([0.0, 0.05, 0.0])
    other = lights.copy()
    other[3] = (255, 0, 0)
    view.draw(snap(moved, colour), other)
    assert log == [("lights", "colors")]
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


def test_the_selection_s_ring_stays_put_for_a_few_centimetres_of_drift(singapore16):
    view, log = scene(singapore16)
    p = singapore16.home + np.array([0.0, 0.0, 10.0])
    lights, colour = np.full((16, 3), 200, np.uint8), np.full(16, GREEN)
    view.select(4)
    view.draw(snap(p, colour), lights)
    log.clear()
    q = p.copy()
    q[3] += (0.0, PICK_SLACK_CM / 100.0 - 0.02, 0.0)              # hovering noise: the fleet moves, the ring not
    view.draw(snap(q, colour), lights)
    assert ("lights", "points") in log and ("pick", "position") not in log
    q[3] += (0.0, 0.05, 0.0)                                       # beyond the slack: it follows
    view.draw(snap(q, colour), lights)
    assert ("pick", "position") in log and np.allclose(view.h_pick.position, q[3], atol=0.006)


def test_a_click_selects_the_drone_its_ray_passes_nearest(singapore16):
    picked = []
    view, _ = scene(singapore16, picked.append)
    p = singapore16.home + np.array([0.0, 0.0, 10.0])
    view.draw(snap(p, np.full(16, GREEN)), np.full((16, 3), 200, np.uint8))
    camera = p[6] + np.array([0.0, -80.0, 30.0])
    assert view.click(camera, p[6] - camera + np.array([0.0, 0.0, 0.3])) == 7 and picked == [7]
    assert view.click(camera, -(p[6] - camera)) is None and picked == [7]      # looking away: nothing


unit = st.floats(-1.0, 1.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(0, 40)), min_size=1, max_size=30),
       st.integers(0, 29), st.tuples(unit, unit, unit).filter(lambda v: np.linalg.norm(v) > 0.1),
       st.floats(5.0, 200.0))
def test_ray_pick_takes_a_point_on_the_ray_and_nothing_far_from_it(points, which, back, dist):
    p = np.array(points, dtype=float)
    k = which % len(p)
    back = np.array(back) / np.linalg.norm(back)
    origin = p[k] + dist * back
    got = ray_pick(p, origin, p[k] - origin)
    assert got is not None
    # Whatever it took lies on the ray at least as well as the point aimed at (that one is on it exactly).
    u = (p[k] - origin) / dist
    rel = p[got] - origin
    along = rel @ u
    assert along > 0 and np.linalg.norm(rel - along * u) <= max(PICK_RADIUS_M, 0.01 * along) + 1e-9
    # A ray that passes every point by more than the pick radius and angle picks nothing.
    e = np.eye(3)[int(np.argmin(np.abs(u)))]
    w = np.cross(u, e) / np.linalg.norm(np.cross(u, e))             # square to the ray
    far = p + 1e4 * w
    assert ray_pick(far, origin, p[k] - origin) is None


def test_put_stores_and_queues_what_the_assignment_would_without_casting_again():
    import viser

    from gcs._viser import put, put_position
    from tests.browser.conftest import free_port

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        queued = []
        cloud = server.scene.add_point_cloud("c", np.zeros((4, 3), np.float32), (1, 2, 3), point_size=1.0)
        html = server.gui.add_html("")
        frame = server.scene.add_frame("f", show_axes=False)
        for h in (cloud, html, frame):
            object.__setattr__(h, "_queue_update", lambda name, value, h=h: queued.append((h, name, value)))
        p = np.arange(12, dtype=np.float32).reshape(4, 3)
        put(cloud, "points", p)
        assert cloud.points.dtype == np.float16 and np.array_equal(cloud.points, p)     # the cloud's own precision
        assert [(h, name) for h, name, _ in queued] == [(cloud, "points")] and np.array_equal(queued[0][2], p)
        cloud.points = p                                      # the ordinary assignment sees it stored: no message
        put(html, "content", "<p>x</p>")
        assert html.content == "<p>x</p>" and queued[-1][1:] == ("content", "<p>x</p>") and len(queued) == 2
        put(frame, "visible", False)                          # a Python property: the ordinary assignment
        assert frame.visible is False and len(queued) == 2
        put_position(frame, (1.0, 2.0, 3.0))
        assert np.allclose(frame.position, (1.0, 2.0, 3.0))
    finally:
        server.stop()
