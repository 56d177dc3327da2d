"""The alarm list, toasts, radios and close pairs."""

from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from gcs.alarms import CLEAR_AFTER_S, MAX_TOASTS, AlarmBook, Condition, RadioMonitor, close_pairs, radio_conditions, toasts
from gcs.fleet import RED, YELLOW
from link.clock import ManualClock
from link.udp import LinkStats


def test_raised_once_kept_then_cleared_after_the_delay_and_kept_in_the_list():
    clock = ManualClock()
    book = AlarmBook(clock)
    gps = {("drone", 3, "precaution"): Condition(RED, 3, "GPS lost: safety descending")}
    assert [a.text for a in book.update(gps)] == ["drone 3: GPS lost: safety descending"]
    clock.advance(0.1)
    assert book.update(gps) == []                                   # known: no second toast
    clock.advance(0.1)
    assert book.update({}) == [] and book.active()                  # gone for a moment: not cleared yet
    clock.advance(0.1)
    book.update(gps)                                                # back before the delay: same alarm
    assert len(book.listing()) == 1
    book.update({})
    clock.advance(0.2)
    book.update({})
    assert book.active()                                            # 0.2 s gone is not gone
    book.update({})
    clock.advance(CLEAR_AFTER_S + 0.01)
    book.update({})
    assert not book.active() and book.listing()[0].cleared_utc is not None and not book.listing()[0].active


def test_worse_is_raised_again_and_acknowledge():
    clock = ManualClock()
    book = AlarmBook(clock)
    book.update({("radio", 1, "down"): Condition(YELLOW, None, "radio 1 down")})
    assert book.acknowledge() == 1 and book.acknowledge() == 0
    raised = book.update({("radio", 1, "down"): Condition(RED, None, "radio 1 down")})
    assert raised and raised[0].severity == RED and not raised[0].acknowledged


def test_the_list_is_bounded_but_keeps_every_active_alarm():
    clock = ManualClock()
    book = AlarmBook(clock)
    for k in range(300):
        book.update({("drone", k, "x"): Condition(YELLOW, k, "x")})
        clock.advance(CLEAR_AFTER_S + 0.1)
    book.update({})
    assert len(book.listing()) <= 200
    many = {("drone", k, "y"): Condition(YELLOW, k, "y") for k in range(250)}
    book.update(many)
    assert len([a for a in book.active() if a.cause == "y"]) == 250


def test_toasts_group_the_same_cause_and_stay_few():
    clock = ManualClock()
    book = AlarmBook(clock)
    raised = book.update({("drone", k, "rtk"): Condition(YELLOW, k, "RTK lost") for k in range(1, 14)})
    assert toasts(raised) == [(YELLOW, "13 drones: RTK lost", "drones 1, 2, 3, 4, 5, 6, 7, 8, 9, 10 and 3 more")]
    raised = book.update({("drone", k, f"c{k}"): Condition(RED if k == 9 else YELLOW, k, f"cause {k}") for k in range(1, 9)}
                         | {("drone", 9, "c9"): Condition(RED, 9, "cause 9")})
    out = toasts(raised)
    assert len(out) == MAX_TOASTS and out[0] == (RED, "drone 9", "cause 9") and "more alarms" in out[-1][1]


def _stats(packets, lost, heard):
    s = LinkStats()
    s.packets, s.lost, s.last_heard = packets, lost, heard
    return s


def test_radio_down_degraded_and_ok():
    mon = RadioMonitor(2, down_after_s=2.0, window_s=5.0, degraded_loss=0.2)
    assert [r.state for r in mon.update(0.0, [_stats(0, 0, None), _stats(0, 0, None)])] == ["idle", "idle"]
    assert radio_conditions(mon.update(0.1, [_stats(0, 0, None), _stats(0, 0, None)])) == {}
    t = 0.0
    for k in range(1, 40):
        t = k * 0.1
        states = mon.update(t, [_stats(100 * k, 0, t), _stats(60 * k, 40 * k, t)])
    assert [r.state for r in states] == ["ok", "degraded"] and abs(states[1].loss - 0.4) < 1e-9
    found = radio_conditions(states)
    assert list(found) == [("radio", 2, "degraded")] and found[("radio", 2, "degraded")].severity == YELLOW
    # Radio 1 goes silent: down, yellow while radio 2 still hears; red once neither does.
    for k in range(40, 80):
        t = k * 0.1
        states = mon.update(t, [_stats(3900, 0, 3.9), _stats(100 * k, 0, t)])
    assert [r.state for r in states] == ["down", "ok"]
    assert radio_conditions(states)[("radio", 1, "down")].severity == YELLOW
    states = mon.update(t + 3, [_stats(3900, 0, 3.9), _stats(100 * 80, 0, t)])
    assert all(c.severity == RED for c in radio_conditions(states).values())


def test_a_radio_that_never_heard_while_the_other_does_is_down():
    mon = RadioMonitor(2, 2.0, 5.0, 0.2)
    for k in range(30):
        states = mon.update(k * 0.1, [_stats(10 * k, 0, k * 0.1), _stats(0, 0, None)])
    assert states[1].state == "down" and "never received" in radio_conditions(states)[("radio", 2, "down")].cause


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(0, 80), st.just(3)), elements=st.floats(-10, 10)), st.floats(0.1, 5.0))
def test_close_pairs_are_every_pair_within_the_distance(p, r):
    got = {(i, j) for i, j, _ in close_pairs(p, r)}
    dist = {(i, j): float(np.linalg.norm(p[i] - p[j])) for i, j in zip(*np.triu_indices(len(p), 1))}
    want = {ij for ij, dd in dist.items() if dd <= r}
    # Pairs at exactly r may fall either side of floating point; every pair clearly inside is found.
    inside = {ij for ij in want if dist[ij] < r - 1e-9}
    assert inside <= got <= want | {ij for ij, dd in dist.items() if abs(dd - r) < 1e-9}
    dists = [dd for _, _, dd in close_pairs(p, r)]
    assert dists == sorted(dists)


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(2, 80), st.just(3)), elements=st.floats(-10, 10)), st.floats(0.1, 5.0))
def test_the_nearest_pair_is_the_closest_of_all(p, r):
    from gcs.alarms import nearest_and_close_pairs

    pairs, (i, j, dist) = nearest_and_close_pairs(p, r)
    every = [np.linalg.norm(p[a] - p[b]) for a, b in zip(*np.triu_indices(len(p), 1))]
    assert i < j and abs(dist - min(every)) < 1e-9 and abs(np.linalg.norm(p[i] - p[j]) - dist) < 1e-9
    assert pairs == close_pairs(p, r)


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(2, 40), st.just(3)), elements=st.floats(-10, 10)), st.floats(0.1, 5.0))
def test_every_pair_compared_directly_finds_what_the_tree_finds(p, r):
    import gcs.alarms as alarms

    direct, (_, _, d_direct) = alarms.nearest_and_close_pairs(p, r)
    assert len(p) <= alarms.BRUTE_FORCE_MAX
    saved, alarms.BRUTE_FORCE_MAX = alarms.BRUTE_FORCE_MAX, 0
    try:
        tree, (_, _, d_tree) = alarms.nearest_and_close_pairs(p, r)
    finally:
        alarms.BRUTE_FORCE_MAX = saved
    assert abs(d_direct - d_tree) < 1e-9
    on_r = lambda pairs: {(i, j) for i, j, dd in pairs if abs(dd - r) > 1e-9}  # noqa: E731
    assert on_r(direct) == on_r(tree)


def test_the_list_version_moves_only_when_the_list_does():
    clock = ManualClock()
    book = AlarmBook(clock)
    v = book.version
    found = {("drone", 1, "rtk_lost"): Condition(YELLOW, 1, "RTK lost")}
    book.update(found)
    assert book.version > v
    v = book.version
    book.update(found)                                       # the same conditions: nothing to redraw
    assert book.version == v
    book.update({("drone", 1, "rtk_lost"): Condition(YELLOW, 1, "RTK lost, again")})
    assert book.version > v                                  # reworded
    v = book.version
    book.acknowledge()
    assert book.version > v
    v = book.version
    book.acknowledge()                                       # nothing new to acknowledge
    assert book.version == v
    book.update({})
    clock.advance(CLEAR_AFTER_S + 0.1)
    book.update({})
    assert book.version > v and not book.active()            # cleared


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(2, 40), st.just(3)), elements=st.floats(-10, 10)), st.floats(0.1, 5.0))
@example(np.array([[0.0, 1.0, 1.0], [1.0, 1.0, 1.0]]), 1.0)           # a pair exactly r apart: not closer than r
def test_without_the_nearest_query_the_tree_gives_the_same_pairs_and_their_closest(p, r):
    import gcs.alarms as alarms

    saved, alarms.BRUTE_FORCE_MAX = alarms.BRUTE_FORCE_MAX, 0
    try:
        full, closest = alarms.nearest_and_close_pairs(p, r)
        pairs, got = alarms.nearest_and_close_pairs(p, r, nearest=False)
    finally:
        alarms.BRUTE_FORCE_MAX = saved
    assert pairs == full
    if pairs:
        assert got == pairs[0] and abs(got[2] - closest[2]) < 1e-9       # the closest of all is under r
    else:
        assert got is None


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(2, 30), st.just(3)), elements=st.floats(-20, 20)),
       arrays(np.float64, st.tuples(st.just(30), st.just(3)), elements=st.floats(-1.5, 1.5)), st.floats(0.1, 5.0))
def test_separated_since_proves_only_what_holds(p, moves, r):
    from gcs.alarms import separated_since

    every = lambda q: min(np.linalg.norm(q[a] - q[b]) for a, b in zip(*np.triu_indices(len(q), 1)))   # noqa: E731
    d_ref = every(p)
    now = p + moves[: len(p)]
    if separated_since(p, d_ref, now, r):
        assert every(now) >= r - 1e-9
    assert separated_since(p, d_ref, p, r) == (d_ref >= r)          # nothing moved: exactly the old answer
