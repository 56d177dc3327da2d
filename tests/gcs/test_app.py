"""The ground station without its page: a command repeated to the drones that did not answer, same sequence number."""

from __future__ import annotations

from choreography.compile import compile_show
from choreography.source import parse_show
from gcs.app import GroundStation
from link import _dialect as d
from link.clock import ManualClock
from link.keys import MasterKey
from tests.conftest import ROOT


def test_repeat_unanswered_resends_the_same_command_to_the_silent_drones_only():
    show = compile_show(parse_show(ROOT / "shows" / "singapore16.toml"))
    gs = GroundStation(show, MasterKey(1, bytes(32)), ManualClock(), [("127.0.0.1", 0)], gui=False)
    sent: list[tuple[int, list]] = []
    gs.endpoint.send = lambda n, msgs: sent.append((n, msgs)) or 1
    gs.send_command("land", (1, 2, 3))
    land = next(c for c in gs.registry.commands.values() if c.command == "land")
    assert [n for n, _ in sent] == [1, 2, 3]
    sent.clear()
    gs.registry.on_ack(2, d.MAVLink_ns_command_ack_message(land.seq, d.NS_CMD_LAND, d.NS_RESULT_ACCEPTED, b""))
    assert gs.repeat_unanswered(land.seq) == (1, 3)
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
