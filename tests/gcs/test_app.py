"""The ground station without its page: a command repeated to the drones that did not answer, same sequence number;
the abort routes drawn for a selected drone."""

from __future__ import annotations

import numpy as np
import pytest

from choreography.showfile import route_trajectory
from gcs.app import GroundStation, abort_route
from gcs.orders import COMMAND_TIMEOUT_S, REPEAT_AFTER_S, REPEATS
from gcs.panels.commands import CommandsPanel
from link import _dialect as d
from link.clock import ManualClock
from link.keys import MasterKey
from tests.gcs.test_fleet import status


def test_repeat_unanswered_resends_the_same_command_to_the_silent_drones_only(singapore16):
    show = singapore16
    gs = GroundStation(show, MasterKey(1, bytes(32)), ManualClock(), [("127.0.0.1", 0)], gui=False)
    sent: list[tuple[int, list]] = []
    gs.endpoint.send = lambda n, msgs: sent.append((n, msgs)) or 1
    gs.send_command("land", (1, 2, 3))
    land = next(c for c in gs.registry.commands.values() if c.command == "land")
    assert [n for n, _ in sent] == [1, 2, 3]
    sent.clear()
    gs.registry.on_ack(2, d.MAVLink_ns_command_ack_message(land.seq, d.NS_CMD_LAND, d.NS_RESULT_ACCEPTED, b""))
    assert gs.repeat_unanswered(land.seq) == (1, 3)
    assert land.repeats == {1: 1, 3: 1}                            # counted: the line says retried
    assert [(n, m.seq, m.target_system, m.command) for n, (m,) in sent] == [
        (1, land.seq, 1, d.NS_CMD_LAND), (3, land.seq, 3, d.NS_CMD_LAND)]
    sent.clear()
    gs.registry.on_ack(1, d.MAVLink_ns_command_ack_message(land.seq, d.NS_CMD_LAND, d.NS_RESULT_REJECTED, b"no"))
    gs.registry.on_ack(3, d.MAVLink_ns_command_ack_message(land.seq, d.NS_CMD_LAND, d.NS_RESULT_ACCEPTED, b""))
    assert gs.repeat_unanswered(land.seq) == () and not sent      # a refusal is an answer too
    assert gs.repeat_unanswered(9999) == ()                         # never sent
    # The registry keeps the recent commands only: what it forgot is not repeated either.
    for _ in range(300):
        gs.send_command("land", (1,))
    assert land.seq not in gs.registry.commands and gs.repeat_unanswered(land.seq) == ()
    assert len(gs._sent) <= len(gs.registry.commands)


def test_a_dashboard_command_a_drone_dropped_is_repeated_and_its_line_says_retried_and_never_answered(singapore16):
    """Drone 2 drops the first copy of every command and answers the repeat; drone 3 never answers."""
    show = singapore16
    clock = ManualClock()
    gs = GroundStation(show, MasterKey(1, bytes(32)), clock, [("127.0.0.1", 0)], gui=False)
    for n in (1, 2, 3):
        gs.registry.on_status(n, status(mode=d.NS_MODE_PATH))
    got: dict[int, int] = {}
    sent: list[int] = []

    def drone(n, msgs):
        sent.append(n)
        got[n] = got.get(n, 0) + 1
        (m,) = msgs
        if n == 1 or n == 2 and got[n] >= 2:                     # drone 2 loses the first copy
            gs.registry.on_ack(n, d.MAVLink_ns_command_ack_message(m.seq, m.command, d.NS_RESULT_ACCEPTED, b""))
        return 1

    gs.endpoint.send = drone
    panel = CommandsPanel(None, gs)
    panel.h_acks = type("Md", (), {"content": ""})()
    gs.send_command("land", (1, 2, 3))
    land = next(c for c in gs.registry.commands.values() if c.command == "land")
    assert sent == [1, 2, 3] and gs.repeat_due() == []
    panel.update(clock.now())
    assert "1 accepted" in panel.h_acks.content and "waiting for 2" in panel.h_acks.content
    clock.advance(REPEAT_AFTER_S)
    assert gs.repeat_due() == [(land.seq, (2, 3))]
    assert sent[3:] == [2, 3] and land.acks[2] == ("accepted", "")
    panel.update(clock.now())
    assert "2 accepted" in panel.h_acks.content and "retried 1 (drone 2)" in panel.h_acks.content
    assert "waiting for 1 (sent twice)" in panel.h_acks.content
    while clock.now() - land.sent_at <= COMMAND_TIMEOUT_S + 1.0:
        clock.advance(0.1)
        gs.repeat_due()
    assert got == {1: 1, 2: 2, 3: 1 + REPEATS}                    # drone 3: the first send and REPEATS more
    panel.update(clock.now())
    assert panel.h_acks.content.endswith("; retried 1 (drone 2); never answered: 1 (drone 3), sent 3 times")
    assert "land to drones 1-3: 2 accepted" in panel.h_acks.content


@pytest.mark.parametrize("kind", ["return", "landing"])
def test_abort_route_runs_from_the_drone_to_the_ground(singapore16, kind):
    show = singapore16
    for t in (5.0, 60.0, 200.0):
        pts, depart, end = abort_route(show, 7, t, kind)
        assert pts.shape[1:] == (3,) and len(pts) >= 2
        assert np.allclose(pts[0], show.trajectories[6].evaluate(t), atol=1e-9)           # from where it is now
        assert pts[-1, 2] == pytest.approx(0.0, abs=1e-9)                                 # down on the ground
        if kind == "return":
            assert np.allclose(pts[-1], show.home[6], atol=1e-9)
        dep, tr = route_trajectory(show, kind, 6, t)
        assert depart == dep.depart_s >= t - 1e-9 and end == pytest.approx(tr.breaks[-1])
        # After the departure the points are the stored route's, not the show's.
        after = np.arange(depart, end, 0.5)
        assert np.allclose(pts[-len(after) - 1:-1], tr.evaluate(after), atol=1e-9)
    # Once the landing has started there is no route: the show's own landing is the way down.
    assert abort_route(show, 7, show.segments.landing_start_s + 1.0, kind) is None
    assert abort_route(show, 17, 60.0, kind) is None


def test_the_statuses_the_link_hands_over_are_taken_at_the_next_update_and_before_an_answer(singapore16):
    from tests.gcs.test_fleet import _wire

    gs = GroundStation(singapore16, MasterKey(1, bytes(32)), ManualClock(), [("127.0.0.1", 0)], gui=False)
    gs.endpoint.send = lambda n, msgs: 1
    for n in (1, 2, 3):
        gs._on_message(n, _wire([status(mode=d.NS_MODE_HOLD)])[0], 0)
    assert not gs.registry.drones                       # held for the update: one batch
    gs.redraw()
    assert sorted(gs.registry.drones) == [1, 2, 3] and gs.monitor.last.mode.tolist() == [d.NS_MODE_HOLD] * 3
    gs.send_command("land", (1, 2, 3))
    land = max(gs.registry.commands)
    # Drone 2 lands and then says it accepted: the status it sent first is taken before its answer.
    gs._on_message(2, _wire([status(mode=d.NS_MODE_LAND)])[0], 0)
    gs._on_message(2, d.MAVLink_ns_command_ack_message(land, d.NS_CMD_LAND, d.NS_RESULT_ACCEPTED, b""), 0)
    assert 2 in gs.registry.commands[land].executed
    # A drone heard for the first time is known before its plan is relayed or its clock measured.
    gs._on_message(4, _wire([status()])[0], 0)
    gs._on_message(4, d.MAVLink_timesync_message(int(1e9), int(1e9)), 0)
    assert 4 in gs.registry.drones and gs.registry.drones[4].sync

