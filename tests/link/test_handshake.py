"""Sessions under attack: nonce reuse, replays across sessions, restarts, forged handshakes, floods.

Driven without sockets (`tests.link.wire.Air`) on a ManualClock: every datagram either side sends is
recorded, can be dropped, replayed or forged.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import link.handshake as hs
from link._aead import Aead
from link import _dialect as d
from link.channel import WINDOW, TYPE_COOKIE, TYPE_DATA, TYPE_HINT, TYPE_INIT, TYPE_RESPONSE
from link.handshake import (COOKIELESS_BURST, HANDSHAKE_RETRY_S, PREVIOUS_TTL_S, SILENCE_REKEY_S, build_init,
                            handshake_keys)
from tests.link.wire import MASTER, Air, Fleet, cmd as _cmd, status as _status

SLOW = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def test_a_session_is_up_after_one_round_trip_and_carries_both_ways():
    f = Fleet()
    assert f.drone.session_id is not None and f.drone.session_id == f.ground.session_of(3)
    assert all(not st.rejected for st in f.ground.receiver.stats + f.drone.receiver.stats)   # a clean start
    assert f.ground.send(3, [_cmd(1)]) == 2
    assert f.drone.send([_status(1)]) == 2
    f.air.deliver()
    assert f.commands() == [1] and len(f.ground_got) == 1
    kinds = [r.data[1] for r in f.air.log]
    assert kinds[:4] == [TYPE_INIT, TYPE_INIT, TYPE_RESPONSE, TYPE_RESPONSE]     # one exchange, on both links


# -------------------------------------------------------------------------------- nonce reuse, lost state


@SLOW
@given(st.integers(2, 4), st.integers(1, 6), st.booleans())
def test_no_key_and_nonce_pair_ever_repeats_across_runs_without_any_state(runs, n_msgs, restart_midway):
    # Every run starts from nothing on disk (the old design's lost epoch file), and the same key file
    # may be used by two processes at once (two drones here): every (key, nonce) sealed must be unique.
    sealed: list[tuple[bytes, bytes]] = []                  # (key, nonce) of every encryption
    real_init, real_seal, real_raw = Aead.__init__, Aead.seal, Aead.seal_raw
    key_of: dict[int, tuple[Aead, bytes]] = {}               # keeps each Aead alive, so ids are not reused

    def init(self, key, salt):
        real_init(self, key, salt)
        key_of[id(self)] = (self, key)

    def seal(self, counter, plaintext, aad):
        sealed.append((key_of[id(self)][1], self._salt + counter.to_bytes(8, "big")))
        return real_seal(self, counter, plaintext, aad)

    def seal_raw(self, counter_bytes, plaintext, aad):
        sealed.append((key_of[id(self)][1], self._salt + counter_bytes))
        return real_raw(self, counter_bytes, plaintext, aad)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Aead, "__init__", init)
        mp.setattr(Aead, "seal", seal)
        mp.setattr(Aead, "seal_raw", seal_raw)
        for _ in range(runs):
            f = Fleet()
            twin = f.air.start_drone(3)                         # a second process with the same key file
            f.air.deliver()
            for k in range(n_msgs):
                f.drone.send([_status(k)])
                twin.send([_status(k)])
                f.ground.send(3, [_cmd(k)])
                if restart_midway and k == n_msgs // 2:
                    f.start_ground()
                f.air.step(0.01)
    assert len(sealed) > runs * n_msgs
    assert len(sealed) == len(set(sealed))
    keys = {k for k, _ in sealed}
    assert len(keys) >= 2 * runs                              # a key per session and direction, never shared


def test_two_runs_sending_the_same_bytes_produce_unrelated_ciphertexts():
    # The attack the old design allowed: same key, same counter in two runs, so C1 xor C2 = P1 xor P2.
    outs = []
    for _ in range(2):
        f = Fleet()
        f.drone.send([_status(7)])
        f.air.deliver()
        data = [r.data for r in f.air.log if r.data[1] == TYPE_DATA and r.src[0].startswith("drone")]
        outs.append(data[1])                                  # [0] is the empty confirmation
    a, b = outs
    assert a[8:16] == b[8:16]                                 # the same counter in both runs...
    assert a[16:] != b[16:]                                   # ...under different keys


# ------------------------------------------------------------------------- replay across sessions, restarts


@SLOW
@given(restart=st.sampled_from(["ground", "drone", "both"]), wait=st.booleans())
def test_nothing_recorded_in_an_earlier_session_is_accepted_in_a_later_one(restart, wait):
    f = Fleet()
    for k in range(3):
        f.ground.send(3, [_cmd(10 + k)])
        f.drone.send([_status(k)])
    f.air.deliver()
    recorded = list(f.air.log)
    old_session = f.drone.session_id
    assert f.commands() == [10, 11, 12]
    if restart in ("ground", "both"):
        f.start_ground()
    if restart in ("drone", "both"):
        f.start_drone()
    f.fly(1.0)                                                # hint or init, new session
    if wait:
        f.fly(PREVIOUS_TTL_S + 0.1)                           # the old session is gone everywhere
    new_session = f.drone.session_id
    assert new_session != old_session and new_session == f.ground.session_of(3)
    before_drone, before_ground = list(f.drone_got), list(f.ground_got)
    for r in recorded:                                        # every datagram of the old session, to both sides
        for dst in [("ground", r.link)] + [a for a, (ep, _) in f.air._where.items() if ep is f.drone]:
            f.air.inject(r.data, dst, src=r.src, link=dst[1])
    f.air.deliver()
    assert [m for m in f.drone_got if m not in before_drone] == []
    assert len(f.ground_got) == len(before_ground)
    assert f.drone.session_id == new_session == f.ground.session_of(3)   # nothing knocked the session over
    assert f.commands() == [10, 11, 12]
    f.ground.send(3, [_cmd(20)])
    f.air.deliver()
    assert f.commands() == [10, 11, 12, 20]


@pytest.mark.parametrize("restart", ["ground", "drone"])
@pytest.mark.parametrize("alive", [0, 1])
def test_either_side_restarting_is_commanded_within_a_second_on_either_link(restart, alive):
    f = Fleet()
    f.air.drop = lambda r: r.link != alive                    # only one radio works
    f.fly(0.5)
    if restart == "ground":
        f.start_ground()
    else:
        f.start_drone()
    new = f.ground if restart == "ground" else f.drone
    fresh = {a for a, (ep, _) in f.air._where.items() if ep is new}
    heard_at = None                                           # the other side first hears the restarted one
    got_at = None
    for k in range(300):                                      # 3 s in 10 ms steps
        if k % 10 == 0:
            f.drone.send([_status(k)])
        f.ground.send(3, [_cmd(100 + k)])
        f.air.clock.advance(0.01)
        f.drone.poll()
        for r in f.air.queue:
            if heard_at is None and r.link == alive and (r.dst in fresh if restart == "ground" else r.src in fresh):
                heard_at = f.air.clock.now()
        f.air.deliver()
        if got_at is None and f.commands() and f.commands()[-1] >= 100:
            got_at = f.air.clock.now()
            break
    assert got_at is not None, "never commandable after the restart"
    assert heard_at is not None and got_at - heard_at <= 1.0
    assert set(r.link for r in f.air.log[-5:]) >= {alive}


def test_restarted_ground_is_hinted_and_the_old_drone_session_keeps_no_lockout():
    f = Fleet()
    old = f.drone.session_id
    f.start_ground()
    f.drone.send([_status(1)])
    f.air.deliver()
    g = f.ground.receiver.stats[0]
    assert g.rejected.get("unknown_session") == 1                       # the old session's datagram
    kinds = [r.data[1] for r in f.air.log[-8:]]
    assert TYPE_HINT in kinds and TYPE_INIT in kinds
    assert f.drone.session_id not in (None, old) and f.ground.session_of(3) == f.drone.session_id
    assert f.ground.send(3, [_cmd(5)]) == 2
    f.air.deliver()
    assert f.commands() == [5]


def test_a_replayed_hint_does_nothing_once_its_session_is_gone():
    f = Fleet()
    f.start_ground()
    f.drone.send([_status(1)])
    f.air.deliver()
    hints = [r for r in f.air.log if r.data[1] == TYPE_HINT]
    assert hints
    session = f.drone.session_id
    started = f.drone.sessions.handshakes_started
    for h in hints * 3:
        f.air.inject(h.data, h.dst, link=h.link)
    f.air.deliver()
    assert f.drone.session_id == session and f.drone.sessions.handshakes_started == started
    assert f.drone.receiver.stats[0].rejected.get("stale_handshake", 0) >= 1


def test_silence_and_age_start_a_new_session_without_losing_a_command(monkeypatch):
    monkeypatch.setattr(hs, "REKEY_AFTER_S", 5.0)
    f = Fleet()
    first = f.drone.session_id
    f.fly(6.0)                                                # past REKEY_AFTER_S: a new session
    second = f.drone.session_id
    assert second != first and f.ground.session_of(3) == second
    f.air.drop = lambda r: r.dst[0].startswith("drone")      # the downlink goes quiet
    f.fly(SILENCE_REKEY_S + HANDSHAKE_RETRY_S)
    assert f.drone.sessions.outstanding is not None          # it is trying, on the old session meanwhile
    f.air.drop = None
    f.fly(1.0)
    assert f.drone.session_id not in (first, second) and f.ground.session_of(3) == f.drone.session_id
    for k in range(5):
        f.ground.send(3, [_cmd(50 + k)])
        f.air.step(0.01)
    assert f.commands()[-5:] == [50, 51, 52, 53, 54]


def test_a_command_in_flight_during_a_rekey_still_arrives():
    f = Fleet()
    f.drone.sessions._initiate(f.air.clock.now())            # a rekey starts...
    f.drone._flush()
    f.air.drop = lambda r: r.data[1] == TYPE_DATA and r.src[0].startswith("drone")   # ...its confirmation is late
    f.air.deliver()
    assert f.drone.session_id != f.ground.session_of(3)      # drone on the new session, ground still on the old
    f.ground.send(3, [_cmd(9)])                               # sent on the old session
    f.air.deliver()
    assert f.commands() == [9]                                # the previous session is accepted a while


# --------------------------------------------------------------------------------------- forged handshakes


def _snapshot(f: Fleet):
    g = f.ground.sessions
    p = g.peer(3)
    return (f.drone.session_id, f.ground.session_of(3), len(p.pending), dict(g.by_index).keys(),
            f.drone.sessions.outstanding, f.drone.sessions.handshakes_started, g.handshakes_answered)


@settings(max_examples=150, deadline=None)
@given(kind=st.sampled_from([TYPE_INIT, TYPE_RESPONSE, TYPE_COOKIE, TYPE_HINT]), body=st.binary(max_size=80),
       to_ground=st.booleans())
def test_a_forged_handshake_changes_nothing(kind, body, to_ground):
    f = _forged_fleet()
    before = _snapshot(f)
    n_log = len(f.air.log)
    dg = bytes([2, kind, 1, 3 if to_ground else 0]) + body
    f.air.inject(dg, ("ground", 0) if to_ground else _drone_addr(f, 0))
    f.air.deliver()
    assert _snapshot(f) == before
    assert len(f.air.log) == n_log + 1                       # nothing was sent in answer


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_a_bit_flipped_genuine_handshake_changes_nothing(data):
    f = _forged_fleet()
    genuine = [r for r in f.air.log if r.data[1] != TYPE_DATA]
    r = data.draw(st.sampled_from(genuine))
    raw = bytearray(r.data)
    k = data.draw(st.integers(4, len(raw) - 1))
    raw[k] ^= 1 << data.draw(st.integers(0, 7))
    before = _snapshot(f)
    n_log = len(f.air.log)
    f.air.inject(bytes(raw), r.dst, link=r.link)
    f.air.deliver()
    assert _snapshot(f) == before and len(f.air.log) == n_log + 1


_CACHE: dict = {}


def _forged_fleet() -> Fleet:
    f = Fleet()
    f.fly(0.3)
    return f


def _drone_addr(f: Fleet, link: int):
    return next(a for a, (ep, lk) in f.air._where.items() if ep is f.drone and lk == link)


# ------------------------------------------------------------------------------------------------- floods


def _recorded_inits(n: int) -> list[bytes]:
    """Genuine INITs of drone 3 from `n` earlier runs (what an attacker in radio range collects)."""
    out = []
    hk = handshake_keys(MASTER.derive(3))
    from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey

    for k in range(n):
        pub = X25519PrivateKey.generate().public_key().public_bytes_raw()
        out.append(build_init(hk, 1000 + k, pub))
    return out


@settings(max_examples=10, deadline=None)
@given(st.integers(20, 200), st.integers(1, 20))
def test_a_flood_of_replayed_handshakes_cannot_starve_the_drone(n_replays, per_step):
    f = Fleet()
    replays = _recorded_inits(n_replays)
    f.start_ground()                                          # a fresh ground, the flood begins
    answered0 = f.ground.sessions.handshakes_answered
    f.start_drone()                                           # and the real drone starts now
    t0 = f.air.clock.now()
    up_at = None
    k = 0
    while f.air.clock.now() - t0 < 2.0:
        for _ in range(per_step):
            f.air.inject(replays[k % len(replays)], ("ground", k % 2), src=("attacker", k % 2))
            k += 1
        f.drone.send([_status(k)])
        f.air.step(0.01)
        if up_at is None and f.ground.session_of(3) == f.drone.session_id is not None:
            up_at = f.air.clock.now()
    assert up_at is not None and up_at - t0 <= 1.0
    assert f.ground.send(3, [_cmd(77)]) >= 1
    f.air.deliver()
    assert f.commands() == [77]
    # Replays cost at most the cookieless allowance in X25519 work, plus the real drone's handshakes.
    elapsed = f.air.clock.now() - t0
    answered = f.ground.sessions.handshakes_answered - answered0
    assert answered <= COOKIELESS_BURST + hs.COOKIELESS_PER_S * elapsed + f.drone.sessions.handshakes_started + 1
    assert f.ground.receiver.stats[0].rejected.get("cookie_required", 0) > 0


def test_copies_of_a_genuine_init_are_answered_without_new_work():
    f = Fleet()
    init = next(r for r in f.air.log if r.data[1] == TYPE_INIT)
    answered = f.ground.sessions.handshakes_answered
    for _ in range(50):
        f.air.inject(init.data, ("ground", 0), src=("attacker", 0))
    f.air.step(1.0)
    assert f.ground.sessions.handshakes_answered == answered
    assert f.drone.session_id == f.ground.session_of(3)


def test_under_load_the_real_drone_gets_in_with_a_cookie():
    f = Fleet()
    for init in _recorded_inits(COOKIELESS_BURST):            # the allowance is spent by replays
        f.air.inject(init, ("ground", 0))
    f.air.deliver()
    f.start_drone()
    f.air.deliver()
    kinds = [r.data[1] for r in f.air.log]
    assert TYPE_COOKIE in kinds
    assert f.drone.session_id is not None and f.drone.session_id == f.ground.session_of(3)
    mine = {a for a, (ep, _) in f.air._where.items() if ep is f.drone}
    cookie = next(r for r in f.air.log if r.data[1] == TYPE_COOKIE and r.dst in mine)
    f.air.inject(cookie.data, cookie.dst, link=cookie.link)   # a replayed cookie: stale
    f.air.deliver()
    assert f.drone.receiver.stats[cookie.link].rejected.get("stale_handshake", 0) >= 1


# ----------------------------------------------------------------------------- duplicates and addresses


@settings(max_examples=100, deadline=None)
@given(st.binary(min_size=17, max_size=120))
def test_an_unauthenticated_duplicate_moves_no_address(body):
    f = Fleet()
    f.drone.send([_status(1)])
    f.air.deliver()
    real = [r for r in f.air.log if r.data[1] == TYPE_DATA and r.src[0].startswith("drone")][-1]
    addrs = f.ground.sessions.addresses(3)
    dups = [s.duplicates for s in f.ground.receiver.stats]
    forged = real.data[:16] + body                            # a seen header, a made-up body
    f.air.inject(forged, ("ground", 1), src=("attacker", 1))
    f.air.deliver()
    assert f.ground.sessions.addresses(3) == addrs
    assert [s.duplicates for s in f.ground.receiver.stats] == dups
    assert f.ground.receiver.stats[1].rejected.get("bad_tag", 0) + f.ground.receiver.stats[1].rejected.get(
        "replayed", 0) == 1


def test_an_authentic_copy_teaches_the_second_link():
    f = Fleet(n_links=2)
    f.air.drop = lambda r: r.link == 1 and r.src[0].startswith("drone")
    f.drone.send([_status(1)])
    f.air.deliver()
    f.air.drop = None
    real = [r for r in f.air.log if r.data[1] == TYPE_DATA and r.link == 0 and r.src[0].startswith("drone")][-1]
    link1 = f.ground.sessions.addresses(3)[1]
    f.air.inject(real.data, ("ground", 1), src=("drone relay", 1))  # the genuine bytes, late, on link 1
    f.air.deliver()
    assert f.ground.receiver.stats[1].duplicates >= 1
    assert f.ground.sessions.addresses(3)[1] == ("drone relay", 1) != link1
    f.air.inject(real.data, ("ground", 1), src=("elsewhere", 1))     # once more: a replay, teaches nothing
    f.air.deliver()
    assert f.ground.sessions.addresses(3)[1] == ("drone relay", 1)


def test_a_huge_counter_jump_from_the_peer_costs_nothing():
    f = Fleet()
    f.drone.sessions.current.counter.value = (1 << 63) - 1
    f.drone.send([_status(1)])
    f.air.deliver()
    w = f.ground.sessions.sending(3).window
    assert w.highest == 1 << 63 and w.bits.bit_length() <= 2 * WINDOW
    assert len(f.ground_got) == 1


# ------------------------------------------------------------------------------------ formats, pinned


def test_handshake_key_derivation_is_pinned():
    # HKDF-SHA256 over the drone key file's contents, salt "nightshow-session-v2": a change here would make
    # ground and drones of different versions unable to shake hands, so it must be deliberate.
    hk = handshake_keys(MASTER.derive(7))
    assert hk.mac_key.hex() == "88d655e8f7788281334816858c689291f7461d2e0edf9f1d0ccbea5b932a7f2b"
    assert hk.kdf_key.hex() == "daef09a239a6c372f7b668f1d45f01eb7bde18a7962611d489775088bfdde19a"
    assert handshake_keys(MASTER.derive(8)).mac_key != hk.mac_key


def test_handshake_messages_golden_layout():
    import hashlib
    import hmac as _hmac

    hk = handshake_keys(MASTER.derive(7))
    eph = bytes(range(32))
    init = build_init(hk, 0x0A0B0C0D, eph)
    assert init[:56] == bytes.fromhex(
        "02" "01" "01" "07"            # version 2, type 1 INIT, key id 1, sender drone 7
        "0a0b0c0d"                      # the drone's session index
        + eph.hex()                     # its ephemeral X25519 public key
        + "00" * 16)                    # no cookie
    assert init[56:] == _hmac.new(hk.mac_key, init[:56], hashlib.sha256).digest()[:16]
    resp = hs.build_response(hk, 0x01020304, init, bytes(32), b"RUN!")
    assert resp[:48] == bytes.fromhex(
        "02" "02" "01" "00"            # version 2, type 2 RESPONSE, key id 1, sender the ground
        "01020304"                      # the ground's session index
        "0a0b0c0d"                      # the INIT's index, echoed
        + "00" * 32                     # the ground's ephemeral public key
        + b"RUN!".hex())                # the ground process's run id
    assert resp[48:] == _hmac.new(hk.mac_key, init[56:] + resp[:48], hashlib.sha256).digest()[:16]
    cookie = hs.build_cookie_reply(hk, init, b"C" * 16)
    assert cookie[:24] == bytes.fromhex("02" "03" "01" "00" "0a0b0c0d") + b"C" * 16
    assert cookie[24:] == _hmac.new(hk.mac_key, init[56:] + cookie[:24], hashlib.sha256).digest()[:16]
    hint = hs.build_hint(hk, 0x11223344, 99)
    assert hint[:16] == bytes.fromhex("02" "04" "01" "00" "11223344" "0000000000000063")
    assert hint[16:] == _hmac.new(hk.mac_key, hint[:16], hashlib.sha256).digest()[:16]
    assert [len(m) for m in (init, resp, cookie, hint)] == [72, 64, 40, 32]
    up, down, sid = hs.session_keys(hk, init, resp, bytes(32))
    assert sid == hashlib.sha256(init + resp).hexdigest()[:8] and up.key != down.key


def test_a_late_confirmation_is_taken_and_stale_answers_are_swept():
    f = Fleet()
    f.air.drop = lambda r: r.data[1] == TYPE_DATA and r.src[0].startswith("drone")     # confirmations held up
    f.start_drone()
    f.air.deliver()
    held = [r for r in f.air.log if r.data[1] == TYPE_DATA and r.src[0].startswith("drone")][-1]
    assert len(f.ground.sessions.peer(3).pending) == 1
    f.air.clock.advance(hs.PENDING_TTL_S + 1.0)               # a ground stalled for seconds...
    f.air.drop = None
    f.air.inject(held.data, ("ground", 0), src=held.src)
    f.air.deliver()
    assert f.ground.session_of(3) == f.drone.session_id      # ...still takes the drone's confirmation
    # An answer never confirmed (its drone went away) is swept when the next INIT comes.
    f.air.drop = lambda r: r.data[1] == TYPE_DATA and r.src[0].startswith("drone")
    f.start_drone()
    f.air.deliver()
    stale = f.ground.sessions.peer(3).pending[0].channel.local_index
    f.air.clock.advance(hs.PENDING_TTL_S + 1.0)
    f.start_drone()
    f.air.deliver()
    pending = f.ground.sessions.peer(3).pending
    assert len(pending) == 1 and pending[0].channel.local_index != stale
    assert f.ground.sessions.lookup(stale, f.air.clock.now()) is None


def test_a_slow_cookie_round_trip_is_not_cut_short_by_the_retry():
    f = Fleet()
    for init in _recorded_inits(COOKIELESS_BURST):            # the allowance is spent: a cookie is needed
        f.air.inject(init, ("ground", 0))
    f.air.deliver()
    f.start_drone()
    mine = {a for a, (ep, _) in f.air._where.items() if ep is f.drone}
    held = []
    f.air.drop = lambda r: r.src[0] == "ground" and r.dst in mine and not held.append(r)
    f.air.deliver()                                           # the INIT goes out, its cookie is held back
    cookie = next(r for r in held if r.data[1] == TYPE_COOKIE)
    f.air.clock.advance(HANDSHAKE_RETRY_S * 0.8)              # a slow radio: the cookie comes late
    f.air.inject(cookie.data, cookie.dst, src=("late", 0), link=cookie.link)
    f.air.deliver()                                           # the INIT with the cookie; its answer held back
    response = next(r for r in held if r.data[1] == TYPE_RESPONSE)
    f.air.clock.advance(HANDSHAKE_RETRY_S * 0.8)              # the answer is late too
    f.drone.poll()
    assert f.drone.sessions.handshakes_started == 1           # it waited for the answer to its cookie
    f.air.drop = None
    f.air.inject(response.data, response.dst, link=response.link)
    f.air.deliver()
    assert f.drone.session_id is not None and f.drone.session_id == f.ground.session_of(3)


def test_the_drone_checks_every_field_of_a_hint_and_a_cookie():
    f = Fleet()
    d_, hk = f.drone, f.drone.sessions.hk
    cur = d_.sessions.current
    sent = cur.counter.value
    cases = [
        (hs.build_hint(hk, cur.peer_index, 1), None),                  # its first datagram: the confirmation
        (hs.build_hint(hk, cur.peer_index, sent), None),
        (hs.build_hint(hk, cur.peer_index, 0), "stale_handshake"),     # counter 0 is never sent
        (hs.build_hint(hk, cur.peer_index, sent + 1), "stale_handshake"),
        (hs.build_hint(hk, cur.peer_index, (1 << 56) + 1), "stale_handshake"),   # high bytes count
        (hs.build_hint(hk, cur.peer_index ^ 1, 1), "stale_handshake"),  # another session
        (hs.build_hint(handshake_keys(MASTER.derive(4)), cur.peer_index, 1), "bad_handshake"),   # another key
        (hs.build_hint(hk, cur.peer_index, 1)[:-1], "bad_handshake"),  # short
    ]
    for dg, reason in cases:
        d_.sessions.outstanding = None
        assert d_.sessions.on_handshake(dg, 0, None, 0.0) == reason, (dg.hex(), reason)
        assert (d_.sessions.outstanding is not None) == (reason is None)
    # Cookies: only for the handshake in flight, only once, only under this drone's key.
    d_.sessions._initiate(0.0)
    out = d_.sessions.outstanding
    good = hs.build_cookie_reply(hk, out.init, b"C" * 16)
    assert d_.sessions.on_handshake(good[:-1], 0, None, 0.0) == "bad_handshake"
    assert d_.sessions.on_handshake(hs.build_cookie_reply(handshake_keys(MASTER.derive(4)), out.init, b"C" * 16),
                                    0, None, 0.0) == "bad_handshake"
    other = build_init(hk, out.index ^ 1, bytes(32))
    assert d_.sessions.on_handshake(hs.build_cookie_reply(hk, other, b"C" * 16), 0, None, 0.0) == "stale_handshake"
    d_.sessions.outbox.clear()
    assert d_.sessions.on_handshake(good, 0, None, 0.0) is None
    assert d_.sessions.outstanding.init[40:56] == b"C" * 16 and len(d_.sessions.outbox) == 1
    assert d_.sessions.on_handshake(good, 1, None, 0.0) == "stale_handshake"   # the other link's copy
    assert len(d_.sessions.outbox) == 1
    assert d_.sessions.on_handshake(bytes([2, 1, 1, 0]) + bytes(68), 0, None, 0.0) == "bad_handshake"  # an INIT
    assert "session=" in repr(d_.sessions) and "DroneSessions(drone=3" in repr(d_.sessions)


def _fresh_init(hk, index: int, cookie: bytes = hs.NO_COOKIE) -> bytes:
    from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey

    return build_init(hk, index, X25519PrivateKey.generate().public_key().public_bytes_raw(), cookie)


def test_the_ground_checks_every_init():
    g = hs.GroundSessions(MASTER, {3}, 2)
    hk = handshake_keys(MASTER.derive(3))
    a = ("drone", 0)
    init = _fresh_init(hk, 11)
    assert g.on_handshake(init[:-1], 0, a, 0.0) == "bad_handshake"
    assert g.on_handshake(init[:1] + bytes([TYPE_RESPONSE]) + init[2:], 0, a, 0.0) == "bad_handshake"
    assert g.on_handshake(_fresh_init(handshake_keys(MASTER.derive(4)), 12), 0, a, 0.0) == "unknown_sender"
    assert g.on_handshake(build_init(handshake_keys(hs.MasterKey(1, bytes(32)).derive(3)), 13, bytes(32)), 0, a,
                          0.0) == "bad_handshake"                      # another fleet's key
    assert g.outbox == [] and g.handshakes_answered == 0
    assert g.on_handshake(init, 0, a, 0.0) is None and len(g.outbox) == 1 and g.handshakes_answered == 1
    response = g.outbox[0][0]
    assert g.on_handshake(init, 0, a, 0.1) == "stale_handshake"        # the same link again, too soon
    assert g.on_handshake(init, 1, a, 0.1) is None and g.outbox[-1][0] == response    # its twin on link 2
    assert g.on_handshake(init, 0, a, 0.1 + hs.RESEND_S) is None and g.handshakes_answered == 1
    # Past the allowance, a cookie; with it, an answer; beyond the keyed rate, refused.
    for k in range(COOKIELESS_BURST):                        # one used at 0 s, one refilled by 1 s
        assert g.on_handshake(_fresh_init(hk, 20 + k), 0, a, 1.0) is None
    g.outbox.clear()
    late = _fresh_init(hk, 30)
    assert g.on_handshake(late, 0, a, 1.0) == "cookie_required"
    (cookie_dg, link, to), = g.outbox
    assert cookie_dg[1] == TYPE_COOKIE and (link, to) == (0, a)
    assert g.on_handshake(_fresh_init(hk, 31), 0, a, 1.0) == "cookie_required" and len(g.outbox) == 1  # limited
    from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey

    cookie = cookie_dg[8:24]
    with_cookie = build_init(hk, 30, late[8:40], cookie)
    assert g.on_handshake(with_cookie, 0, a, 1.0) is None
    assert g.on_handshake(build_init(hk, 30, late[8:40], bytes(16)[:-1] + b"\1"), 0, a, 1.0) == "cookie_required"
    wrong = build_init(hk, 32, X25519PrivateKey.generate().public_key().public_bytes_raw(), cookie)
    assert g.on_handshake(wrong, 0, a, 1.0) == "cookie_required"       # a cookie is bound to its INIT
    # The cookie outlives one rotation, not two.
    assert g._cookie_ok(g.peer(3), late, cookie, 1.0 + hs.COOKIE_ROTATE_S)
    assert not g._cookie_ok(g.peer(3), late, cookie, 1.0 + 2 * hs.COOKIE_ROTATE_S + 0.1)
    # A key holder flooding with valid cookies is limited too.
    g2 = hs.GroundSessions(MASTER, {3}, 1)
    for k in range(COOKIELESS_BURST):
        g2.on_handshake(_fresh_init(hk, 40 + k), 0, a, 5.0)
    results = []
    for k in range(hs.KEYED_BURST + 2):
        i = _fresh_init(hk, 60 + k)
        g2.outbox.clear()
        g2.on_handshake(i, 0, a, 5.0)
        c = g2._cookie(g2.peer(3), i, g2._secrets(5.0)[0])
        results.append(g2.on_handshake(build_init(hk, 60 + k, i[8:40], c), 0, a, 5.0))
    assert results.count(None) == hs.KEYED_BURST and results[-1] == "handshake_limited"


def test_hints_go_where_the_datagram_came_from_at_a_bounded_rate():
    g = hs.GroundSessions(MASTER, {3}, 2)
    g.on_unknown_session(3, 77, 5, 0, ("d", 0), 0.0)
    g.on_unknown_session(3, 77, 6, 0, ("d", 0), 0.05)                 # the same place, too soon
    g.on_unknown_session(3, 77, 7, 1, ("d", 1), 0.05)                 # the other link
    g.on_unknown_session(3, 77, 8, 0, ("d", 0), 0.0 + hs.REPLY_INTERVAL_S)
    g.on_unknown_session(9, 77, 8, 0, ("d", 0), 1.0)                   # not a drone of this fleet
    g.on_unknown_session(3, 77, 8, 0, None, 1.0)                       # nowhere to send it
    assert [(dg[1], link, to, int.from_bytes(dg[8:16], "big")) for dg, link, to in g.outbox] == [
        (TYPE_HINT, 0, ("d", 0), 5), (TYPE_HINT, 1, ("d", 1), 7), (TYPE_HINT, 0, ("d", 0), 8)]
    assert all(hs._verify(handshake_keys(MASTER.derive(3)).mac_key, dg) for dg, _, _ in g.outbox)


def test_rate_limiters():
    b = hs.TokenBucket(2, 1.0)
    assert [b.take(0.0), b.take(0.0), b.take(0.0), b.take(0.5), b.take(1.0), b.take(10.0), b.take(10.0),
            b.take(10.0)] == [True, True, False, False, True, True, True, False]
    lim = hs.AddressLimiter(0.1, 3)
    assert [lim.allow(k, 0.0) for k in "abca"] == [True, True, True, False]
    assert lim.allow("d", 0.01) and len(lim.last) <= 3               # full: the oldest forgotten, never stricter
    assert lim.allow("a", 0.1)
    # When full, only what is past its interval, then the least recently used, is forgotten.
    lim = hs.AddressLimiter(0.1, 3)
    for k in "abc":
        assert lim.allow(k, 1.00)
    assert lim.allow("a", 1.20)                                      # a is used again: now the newest
    assert lim.allow("d", 1.21)                                      # full: b and c are past, they go
    assert not lim.allow("a", 1.22) and not lim.allow("d", 1.22)     # the recent ones are still limited
    # All recent: the one used longest ago goes, whatever order they first came in.
    lim = hs.AddressLimiter(0.1, 4)
    assert lim.allow("a", 100.00) and lim.allow("b", 100.05) and lim.allow("c", 100.08)
    assert lim.allow("a", 100.11)                                    # a again: now the most recent
    assert lim.allow("d", 100.12)                                    # four: full
    assert lim.allow("e", 100.13)                                    # nothing past its interval: b, the oldest, goes
    assert not lim.allow("a", 100.14) and not lim.allow("c", 100.14) and lim.allow("b", 100.14)


def _beat():
    return d.MAVLink_heartbeat_message(d.MAV_TYPE_GCS, d.MAV_AUTOPILOT_INVALID, 0, 0, d.MAV_STATE_ACTIVE, 3)


def test_a_quiet_healthy_link_keeps_one_session():
    f = Fleet()
    f.air.clock.advance(400.0)                               # not at time 0: created_at must be subtracted
    f.start_drone()
    f.air.deliver()
    started = f.drone.sessions.handshakes_started
    for k in range(300):                                      # 30 s, heartbeats at 1 Hz, status at 10 Hz
        if k % 10 == 0:
            f.ground.send(3, [_beat()])
        f.drone.send([_status(k)])
        f.air.step(0.1)
    assert f.drone.sessions.handshakes_started == started == 1
    assert len(f.drone.sessions.established) == 1
    f.drone.sessions.current.counter.value = hs.REKEY_AFTER_MESSAGES     # the counter limit alone rekeys
    f.drone.poll()
    assert f.drone.sessions.outstanding is not None


def test_an_unanswered_drone_tries_again_every_half_second_with_a_new_handshake():
    f = Fleet()
    f.air.drop = lambda r: r.data[1] == TYPE_INIT             # the ground hears nothing of it
    f.start_drone()
    mine = {a for a, (ep, _) in f.air._where.items() if ep is f.drone}
    for _ in range(16):                                       # 2 s in 1/8 s steps (exact in binary)
        f.air.step(0.125)
    inits = {r.data[4:8] for r in f.air.log if r.data[1] == TYPE_INIT and r.src in mine}
    assert f.drone.sessions.handshakes_started == 5 and len(inits) == 5   # at 0, 0.5, 1.0, 1.5, 2.0 s
    # A hint makes it start at once, and the retries go on from there.
    f = Fleet()
    f.air.drop = lambda r: r.data[1] == TYPE_INIT
    f.start_ground()
    f.drone.send([_status(1)])
    f.air.deliver()
    assert f.drone.sessions.handshakes_started == 2
    f.air.step(HANDSHAKE_RETRY_S)
    assert f.drone.sessions.handshakes_started == 3


def test_sessions_replaced_twice_are_gone_for_good():
    f = Fleet()
    first = f.drone.sessions.current
    undelivered = first.seal(_cmd(1).pack(f.drone.codec._tx))  # sealed, held back by an attacker
    for _ in range(2):
        f.drone.sessions._initiate(f.air.clock.now())          # two rekeys in this run
        f.drone._flush()
        f.air.deliver()
    f.air.clock.advance(0.5)                                    # within the previous one's grace, even
    f.air.inject(undelivered, ("ground", 0), src=("attacker", 0))
    f.air.deliver()
    assert f.ground.receiver.stats[0].rejected.get("unknown_session") == 1
    assert f.ground.session_of(3) == f.drone.session_id != first.session_id
    assert len(f.ground.sessions.by_index) == 2                # current and previous, nothing older
    # The drone's own previous session: taken until its grace ends, then forgotten (and stays so).
    d_ = f.drone.sessions
    prev = d_.previous
    assert d_.lookup(prev.local_index, prev.expires) is prev
    assert d_.lookup(prev.local_index, prev.expires + 0.01) is None
    assert d_.lookup(prev.local_index, prev.expires + 0.02) is None and d_.previous is None
    assert set(d_.by_index) == {d_.current.local_index}


def test_the_cookie_secret_turns_over_once_a_period():
    g = hs.GroundSessions(MASTER, {3}, 1)
    hk = handshake_keys(MASTER.derive(3))
    p = g.peer(3)
    init = _fresh_init(hk, 0x01000005)
    g._secrets(20.0)                                            # the first secret is born at 20 s
    cookie = g._cookie(p, init, g._secrets(20.0)[0])
    for t in (25.0, 25.0, 49.9, 50.0, 50.0, 79.9):             # many checks, one turnover at 50 s
        assert g._cookie_ok(p, init, cookie, t), t
    assert not g._cookie_ok(p, init, cookie, 80.0)              # two turnovers: gone
    # A cookie is bound to the whole INIT index, not only its low bytes.
    other = build_init(hk, 0x02000005, init[8:40])
    assert not g._cookie_ok(p, other, g._cookie(p, init, g._secrets(80.0)[0]), 80.0)


def test_the_drone_checks_every_response():
    g = hs.GroundSessions(MASTER, {3}, 1)
    ds = hs.DroneSessions(MASTER.derive(3), 1)
    ds.start(0.0)
    init = ds.outbox.pop()[0]
    assert g.on_handshake(init, 0, ("d", 0), 0.0) is None
    good = g.outbox.pop()[0]
    flipped = good[:-1] + bytes([good[-1] ^ 1])
    other_index = good[:8] + (int.from_bytes(good[8:12], "big") ^ 1).to_bytes(4, "big") + good[12:]
    low_order = hs.build_response(ds.hk, 5, init, bytes(32), b"RUN!")      # MAC fine, a point of order 1
    for dg, reason in ((good[:-1], "bad_handshake"), (flipped, "bad_handshake"), (other_index, "stale_handshake"),
                       (low_order, "bad_handshake")):
        assert ds.on_handshake(dg, 0, None, 0.0) == reason
        assert ds.current is None and ds.outstanding is not None
    assert ds.on_handshake(good, 0, None, 0.0) is None and ds.current is not None
    assert ds.current.peer_run == g.run_id.hex() and ds.outbox[-1][0][1] == TYPE_DATA   # the confirmation
    assert ds.on_handshake(good, 1, None, 0.0) is None        # its copy from the other link: benign
    assert ds.on_handshake(flipped, 1, None, 0.0) == "stale_handshake"
    assert ds.established == [ds.current.session_id]


def test_session_keys_are_pinned_and_derived_as_documented():
    from cryptography.hazmat.primitives import hashes
    from cryptography.hazmat.primitives.kdf.hkdf import HKDF

    hk = handshake_keys(MASTER.derive(7))
    init = build_init(hk, 1, bytes(range(32)))
    resp = hs.build_response(hk, 2, init, bytes(range(32, 64)), b"RUN!")
    shared = bytes(range(64, 96))
    up, down, sid = hs.session_keys(hk, init, resp, shared)
    # docs/link-protocol.md: HKDF-SHA256, salt = kdf_key, info = "nightshow session v2" || INIT || RESPONSE.
    out = HKDF(hashes.SHA256(), 40, hk.kdf_key, b"nightshow session v2" + init + resp).derive(shared)
    assert (up.key, up.salt, down.key, down.salt) == (out[:16], out[16:20], out[20:36], out[36:40])
    assert (up.key.hex(), up.salt.hex(), down.key.hex(), down.salt.hex(), sid) == (
        "04a8dd373b8f2865a63f785917cf8697", "3d2a3c64", "553dd11ec884890326734bf0efd1471d", "1d79a766", "9c36f65a")


def test_a_fleet_with_another_key_id_shakes_hands():
    master = hs.MasterKey(7, bytes(range(32)))
    air = Air()
    g = air.start_ground(master=master, drones=[3])
    dr = air.start_drone(3, master=master)
    air.deliver()
    assert dr.session_id is not None and g.session_of(3) == dr.session_id
    assert {r.data[2] for r in air.log} == {7}


def test_new_indices_are_never_zero_nor_taken(monkeypatch):
    draws = iter([0, 5, 5, 9])
    monkeypatch.setattr(hs.secrets, "randbits", lambda n: next(draws))
    assert hs._new_index({5}) == 9


def test_keyed_handshakes_refill_and_cookies_from_the_ground_expire():
    g = hs.GroundSessions(MASTER, {3}, 1)
    hk = handshake_keys(MASTER.derive(3))
    a = ("d", 0)
    for k in range(COOKIELESS_BURST):
        assert g.on_handshake(_fresh_init(hk, 100 + k), 0, a, 0.0) is None
    assert g.handshakes_answered == COOKIELESS_BURST

    def keyed(index, t):
        i = _fresh_init(hk, index)
        g.outbox.clear()
        where = ("d", index)                                  # cookies to one address are spaced 0.1 s apart
        assert g.on_handshake(i, 0, where, t) == "cookie_required"
        cookie = g.outbox[-1][0][8:24]
        return i, cookie, g.on_handshake(build_init(hk, index, i[8:40], cookie), 0, where, t)

    results = [keyed(200 + k, 0.0)[2] for k in range(hs.KEYED_BURST)]
    assert results == [None] * hs.KEYED_BURST and keyed(300, 0.0)[2] == "handshake_limited"
    assert keyed(301, 1.0 / hs.KEYED_PER_S + 0.01)[2] is None         # the keyed allowance refills
    i, cookie, answer = keyed(302, 0.5)
    assert answer is None
    late = build_init(hk, 302, i[8:40], cookie)
    assert g._cookie_ok(g.peer(3), late, cookie, 0.5 + hs.COOKIE_ROTATE_S)
    assert not g._cookie_ok(g.peer(3), late, cookie, 0.5 + 2 * hs.COOKIE_ROTATE_S + 0.1)
    assert g.handshakes_answered == COOKIELESS_BURST + hs.KEYED_BURST + 2


def test_the_grounds_memory_of_handshakes_is_bounded():
    g = hs.GroundSessions(MASTER, {3}, 1)
    hk = handshake_keys(MASTER.derive(3))
    a = ("d", 0)
    t = 0.0
    indices = []
    for k in range(hs.MAX_PENDING + 2):                              # unconfirmed answers, 0.01 s apart
        i = _fresh_init(hk, 500 + k)
        g.outbox.clear()
        if g.on_handshake(i, 0, ("d", k), t) == "cookie_required":
            c = g.outbox[-1][0][8:24]
            assert g.on_handshake(build_init(hk, 500 + k, i[8:40], c), 0, ("d", k), t) is None
        indices.append(g.peer(3).pending[-1].channel.local_index)
        t += 0.01
    pending = [pd.channel.local_index for pd in g.peer(3).pending]
    assert pending == indices[-hs.MAX_PENDING:]                      # the oldest answers were dropped...
    assert all(g.lookup(ix, t) is None for ix in indices[:2])        # ...and forgotten
    for k in range(hs.SEEN_INITS + 10):                               # many handshakes over a long night
        t += 2.0
        assert g.on_handshake(_fresh_init(hk, 1000 + k), 0, a, t) is None
    assert len(g.peer(3).seen) == hs.SEEN_INITS and len(g.by_index) <= hs.MAX_PENDING


def test_stragglers_of_the_old_session_reach_the_ground_for_a_while():
    f = Fleet()
    old = f.drone.sessions.current
    in_flight = [old.seal(_status(k).pack(f.drone.codec._tx)) for k in range(2)]
    f.drone.sessions._initiate(f.air.clock.now())                    # a rekey completes...
    f.drone._flush()
    f.air.deliver()
    assert f.ground.session_of(3) != old.session_id
    f.air.clock.advance(PREVIOUS_TTL_S - 0.1)                        # ...and old datagrams still arrive
    f.air.inject(in_flight[0], ("ground", 0), src=("drone 3.1", 0))
    f.air.deliver()
    assert len(f.ground_got) == 1
    f.air.clock.advance(0.2)                                          # past the grace: gone
    f.air.inject(in_flight[1], ("ground", 0), src=("drone 3.1", 0))
    f.air.deliver()
    assert len(f.ground_got) == 1 and f.ground.receiver.stats[0].rejected.get("unknown_session") == 1
    current = f.ground.session_of(3)
    late = old.seal(_status(9).pack(f.drone.codec._tx))               # and stays gone
    f.air.inject(late, ("ground", 0), src=("drone 3.1", 0))
    f.air.deliver()
    assert f.ground.receiver.stats[0].rejected.get("unknown_session") == 2 and f.ground.session_of(3) == current
    f.drone.sessions._initiate(f.air.clock.now())                    # and the next rekey is clean
    f.drone._flush()
    f.air.deliver()
    assert f.ground.session_of(3) == f.drone.session_id != current


def test_the_bucket_refills_at_its_rate():
    b = hs.TokenBucket(1, 4.0)
    assert [b.take(0.0), b.take(0.1), b.take(0.26), b.take(0.3)] == [True, False, True, False]


def test_replays_between_the_answer_and_the_confirmation_displace_nothing():
    f = Fleet()
    f.air.clock.advance(100.0)
    f.air.drop = lambda r: r.data[1] == TYPE_DATA and r.src[0].startswith("drone")     # the confirmation waits
    f.start_drone()
    f.air.deliver()
    held = [r for r in f.air.log if r.data[1] == TYPE_DATA and r.src[0].startswith("drone")][-1]
    f.air.clock.advance(0.1)
    for init in _recorded_inits(2):                           # replays answered meanwhile (cookieless allowance)
        f.air.inject(init, ("ground", 0), src=("attacker", 0))
    f.air.deliver()
    f.air.drop = None
    f.air.clock.advance(0.1)
    f.air.inject(held.data, ("ground", 0), src=held.src)      # then the real drone's confirmation
    f.air.deliver()
    assert f.ground.session_of(3) == f.drone.session_id and f.drone.sessions.handshakes_started == 1


def test_the_next_timer_is_where_poll_acts():
    f = Fleet()
    ds = f.drone.sessions
    due = ds.next_due()
    assert due == ds.last_heard + SILENCE_REKEY_S
    f.air.clock.advance(due - f.air.clock.now() - 0.01)
    f.drone.poll()
    assert ds.outstanding is None                             # not yet
    f.air.clock.advance(0.01)
    f.drone.poll()
    assert ds.outstanding is not None and ds.next_due() == ds.outstanding.started_at + HANDSHAKE_RETRY_S
