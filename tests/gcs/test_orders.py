"""Commands: accepted, rejected (with reasons) and executed counted apart; a rejected take-off changes nothing."""

from __future__ import annotations

from gcs.fleet import ORDERED, FleetRegistry, classify
from gcs.orders import COMMAND_TIMEOUT_S, COMMANDS, REPEAT_AFTER_S, REPEATS
from link import _dialect as d
from link.clock import ManualClock
from tests.gcs.test_fleet import HASH, status


def ack(reg, drone, seq, result=d.NS_RESULT_ACCEPTED, reason=b""):
    reg.on_ack(drone, d.MAVLink_ns_command_ack_message(seq, 0, result, reason))


def fleet(n=4, mode=d.NS_MODE_PATH):
    clock = ManualClock()
    reg = FleetRegistry(clock, HASH, n)
    for k in range(1, n + 1):
        reg.on_status(k, status(mode=mode))
    return clock, reg


def test_tiers():
    assert {n for n, s in COMMANDS.items() if s.tier == "routine"} == {"origin_sync", "preflight_check", "arm"}
    assert {n for n, s in COMMANDS.items() if s.tier == "flight"} == {"takeoff", "land", "return_home", "hold", "abort"}
    assert {n for n, s in COMMANDS.items() if s.tier == "terminate"} == {"terminate"}


def test_accepted_is_not_executed_until_the_mode_changes():
    clock, reg = fleet(4)
    cmd = reg.new_command("return_home", (1, 2, 3, 4))
    for k in (1, 2, 3, 4):
        ack(reg, k, cmd.seq)
    # Three drones were already landing on the operator's order: they accept, but stay in land.
    reg.on_status(1, status(mode=d.NS_MODE_RETURN_HOME, flags=d.NS_LL_ARMED | d.NS_LL_FAILSAFE))
    for k in (2, 3, 4):
        reg.on_status(k, status(mode=d.NS_MODE_LAND))
    o = cmd.outcome(clock.now(), reg.drones, 3.0)
    assert o["accepted"] == [1, 2, 3, 4] and o["executed"] == [1, 2, 3, 4]     # land is a return home's end
    clock2, reg2 = fleet(4, mode=d.NS_MODE_SAFETY_LANDING)
    cmd = reg2.new_command("return_home", (1, 2, 3, 4))
    for k in (1, 2, 3, 4):
        ack(reg2, k, cmd.seq)
    o = cmd.outcome(clock2.now(), reg2.drones, 3.0)
    assert o["executed"] == [] and o["pending"] == [1, 2, 3, 4] and o["not_executed"] == []
    clock2.advance(2.0)                                    # within the time an effect may take: still pending
    assert cmd.outcome(clock2.now(), reg2.drones, 3.0)["not_executed"] == []
    clock2.advance(1.5)
    for k in (1, 2, 3, 4):
        reg2.on_status(k, status(mode=d.NS_MODE_SAFETY_LANDING))
    o = cmd.outcome(clock2.now(), reg2.drones, 3.0)
    assert o["not_executed"] == [(k, "safety_landing") for k in (1, 2, 3, 4)]
    line = cmd.summary(clock2.now(), reg2.drones, 3.0)
    assert line.startswith("return home to drones 1-4: 4 accepted, 0 executed; NOT executed (still safety_landing")


def test_rejections_are_reported_with_their_reasons_and_silence_times_out():
    clock, reg = fleet(3)
    cmd = reg.new_command("land", (1, 2, 3))
    ack(reg, 1, cmd.seq)
    ack(reg, 2, cmd.seq, d.NS_RESULT_REJECTED, b"not flying")
    reg.on_status(1, status(mode=d.NS_MODE_LAND))
    o = cmd.outcome(clock.now(), reg.drones, 3.0)
    assert o["rejected"] == [(2, "not flying")] and o["waiting"] == [3] and o["executed"] == [1]
    clock.advance(3.5)
    line = cmd.summary(clock.now(), reg.drones, 3.0)
    assert line == ("land to drones 1-3: 1 accepted, 1 executed; 1 rejected (not flying: drone 2); never answered: 1 "
                    "(drone 3), sent once")


def test_a_rejected_takeoff_changes_nothing_on_the_station():
    clock, reg = fleet(16)
    first = reg.new_command("takeoff", tuple(range(1, 17)), schedule=(1000.0, 1015.0))
    for k in range(1, 17):
        ack(reg, k, first.seq)
    assert reg.schedule == (1000.0, 1015.0)
    assert sum("take-off scheduled" in e.text for e in reg.events) == 1      # adopted once, not per drone
    # Mid-show, a second take-off: every drone refuses it. The clock keeps the first schedule.
    again = reg.new_command("takeoff", tuple(range(1, 17)), schedule=(2000.0, 2015.0))
    for k in range(1, 17):
        ack(reg, k, again.seq, d.NS_RESULT_REJECTED, b"not in standby")
    assert reg.schedule == (1000.0, 1015.0)
    line = again.summary(clock.now(), reg.drones, 3.0)
    assert "0 accepted" in line and "16 rejected (not in standby: drones 1-16)" in line
    # A repeated answer (a duplicate datagram) changes nothing either.
    ack(reg, 1, again.seq)
    assert again.acks[1] == ("rejected", "not in standby") and reg.schedule == (1000.0, 1015.0)


def test_a_takeoff_is_scheduled_until_t1_then_executed():
    clock, reg = fleet(2, mode=d.NS_MODE_STANDBY)
    cmd = reg.new_command("takeoff", (1, 2), schedule=(100.0, 115.0), effect_after=clock.now() + 30.0)
    ack(reg, 1, cmd.seq)
    ack(reg, 2, cmd.seq)
    clock.advance(10.0)
    assert "2 scheduled" in cmd.summary(clock.now(), reg.drones, 3.0)
    clock.advance(21.0)
    reg.on_status(1, status(mode=d.NS_MODE_TAKEOFF))
    reg.on_status(2, status(mode=d.NS_MODE_STANDBY))
    clock.advance(3.0)
    o = cmd.outcome(clock.now(), reg.drones, 3.0)
    assert o["executed"] == [1] and o["not_executed"] == [(2, "standby")]


def test_the_operators_order_is_known_even_before_its_ack():
    clock, reg = fleet(2)
    reg.new_command("return_home", (1,))
    # The status showing the new mode overtakes the acknowledgement: still the operator's order.
    reg.on_status(1, status(mode=d.NS_MODE_RETURN_HOME, flags=d.NS_LL_ARMED | d.NS_LL_FAILSAFE))
    assert reg.events[-1].kind == "mode"
    a = reg.arrays()
    import numpy as np

    keys = reg.health_keys(a, np.zeros(2, np.int64))
    assert keys[0] & ORDERED and classify(int(keys[0])).colour == 1          # blue
    # A precaution on the other drone (no order) is a failsafe event.
    reg.on_status(2, status(mode=d.NS_MODE_RETURN_HOME, flags=d.NS_LL_ARMED | d.NS_LL_FAILSAFE))
    assert reg.events[-1].kind == "failsafe"


def test_a_rejected_order_is_no_order():
    clock, reg = fleet(1)
    cmd = reg.new_command("land", (1,))
    ack(reg, 1, cmd.seq, d.NS_RESULT_REJECTED, b"not flying")
    assert not reg.drones[1].ordered


def test_preflight_executed_when_the_bit_shows():
    clock, reg = fleet(2, mode=d.NS_MODE_STANDBY)
    cmd = reg.new_command("preflight_check", (1, 2))
    ack(reg, 1, cmd.seq)
    ack(reg, 2, cmd.seq, d.NS_RESULT_REJECTED, b"pre-flight checks have not passed yet")
    assert cmd.outcome(clock.now(), reg.drones, 3.0)["executed"] == [1]


def test_commands_with_no_visible_effect_stop_at_accepted():
    clock, reg = fleet(2, mode=d.NS_MODE_STANDBY)
    cmd = reg.new_command("abort", (1, 2))
    ack(reg, 1, cmd.seq)
    ack(reg, 2, cmd.seq)
    clock.advance(10)
    assert cmd.summary(clock.now(), reg.drones, 3.0) == "abort take-off to drones 1, 2: 2 accepted"


def test_no_answer_is_said_past_the_stated_time_and_a_late_answer_still_counts():
    clock, reg = fleet(3)
    cmd = reg.new_command("land", (1, 2, 3))
    ack(reg, 1, cmd.seq)
    clock.advance(COMMAND_TIMEOUT_S)                         # at the limit: still waiting
    o = cmd.outcome(clock.now(), reg.drones, 3.0)
    assert o["waiting"] == [2, 3] and o["unanswered"] == [] and cmd.state(clock.now()) == "waiting"
    assert "waiting for 2" in cmd.summary(clock.now(), reg.drones, 3.0)
    clock.advance(0.01)
    o = cmd.outcome(clock.now(), reg.drones, 3.0)
    assert o["unanswered"] == [2, 3] and o["waiting"] == [] and cmd.state(clock.now()) == "timed out"
    assert cmd.summary(clock.now(), reg.drones, 3.0).endswith("; never answered: 2 (drones 2, 3), sent once")
    ack(reg, 3, cmd.seq, d.NS_RESULT_REJECTED, b"not flying")      # late, but an answer
    o = cmd.outcome(clock.now(), reg.drones, 3.0)
    assert o["unanswered"] == [2] and o["rejected"] == [(3, "not flying")]


def test_next_change_is_the_first_deadline_to_come():
    clock, reg = fleet(2, mode=d.NS_MODE_PATH)
    cmd = reg.new_command("land", (1, 2))
    t0 = clock.now()
    assert cmd.next_change(t0, 3.0) == t0 + REPEAT_AFTER_S              # the first repeat's
    cmd.repeat_due(t0 + REPEAT_AFTER_S)
    cmd.repeat_due(t0 + 2 * REPEAT_AFTER_S)
    assert cmd.rounds == REPEATS
    assert cmd.next_change(t0, 3.0) == t0 + COMMAND_TIMEOUT_S           # the answers' deadline
    clock.advance(1.0)
    ack(reg, 1, cmd.seq)
    ack(reg, 2, cmd.seq)
    # Both answered: what is left is each effect's deadline, from its acceptance.
    assert cmd.next_change(clock.now(), 3.0) == clock.now() + 3.0
    reg.on_status(1, status(mode=d.NS_MODE_LAND))
    reg.on_status(2, status(mode=d.NS_MODE_LAND))
    assert cmd.next_change(clock.now(), 3.0) == float("inf")            # nothing more is due


def test_the_panel_line_moves_when_a_deadline_passes_with_nothing_heard():
    from gcs.panels.commands import CommandsPanel

    clock, reg = fleet(3)

    class Station:
        registry = reg

    class Md:
        content = ""

    panel = CommandsPanel(None, Station())
    panel.h_acks = Md()
    cmd = reg.new_command("land", (1, 2, 3))
    ack(reg, 1, cmd.seq)
    panel.update(clock.now())
    assert "waiting for 2" in panel.h_acks.content
    clock.advance(COMMAND_TIMEOUT_S + 0.5)                   # no answer, no status: only time passed
    panel.update(clock.now())
    assert "never answered: 2 (drones 2, 3), sent once" in panel.h_acks.content
    ack(reg, 2, cmd.seq)                                     # an answer redraws it at once
    panel.update(clock.now())
    assert "never answered: 1 (drone 3), sent once" in panel.h_acks.content and "2 accepted" in panel.h_acks.content


def test_repeats_are_due_after_the_stated_time_to_the_unanswered_drones_at_most_the_stated_count():
    clock, reg = fleet(3)
    cmd = reg.new_command("land", (1, 2, 3))
    t0 = clock.now()
    assert COMMAND_TIMEOUT_S == REPEAT_AFTER_S * (REPEATS + 1)
    assert reg.due_repeats() == []
    clock.advance(REPEAT_AFTER_S - 0.01)
    assert reg.due_repeats() == []                            # not yet
    ack(reg, 1, cmd.seq)
    clock.advance(0.01)
    assert reg.due_repeats() == [(cmd.seq, (2, 3))]           # the unanswered ones only
    assert reg.due_repeats() == []                            # once per round
    assert "waiting for 2 (sent twice)" in cmd.summary(clock.now(), reg.drones, 3.0)
    ack(reg, 2, cmd.seq, d.NS_RESULT_REJECTED, b"not flying")  # a refusal is an answer
    clock.advance(REPEAT_AFTER_S)
    assert reg.due_repeats() == [(cmd.seq, (3,))]
    for _ in range(5):
        clock.advance(REPEAT_AFTER_S)
        assert reg.due_repeats() == []                        # no more than REPEATS
    assert cmd.repeats == {2: 1, 3: 2} and clock.now() - t0 > COMMAND_TIMEOUT_S
    o = cmd.outcome(clock.now(), reg.drones, 3.0)
    assert o["retried"] == [2] and o["unanswered"] == [3]
    line = cmd.summary(clock.now(), reg.drones, 3.0)
    assert line.endswith("; retried 1 (drone 2); never answered: 1 (drone 3), sent 3 times")
    assert sum("never answered by 1 drone(s) (3) after 2 repeat(s)" in e.text for e in reg.events) == 1
    # A command every drone answered at once is never repeated.
    other = reg.new_command("hold", (1,))
    ack(reg, 1, other.seq)
    clock.advance(REPEAT_AFTER_S)
    assert reg.due_repeats() == [] and other.repeats == {}
