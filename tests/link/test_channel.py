"""Secure channel: AES-GCM vectors, the data datagram's bytes, tampering, the per-link replay window."""

from __future__ import annotations

import tracemalloc

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from link._aead import Aead
from link.channel import (DATA_HEADER, DATA_HEADER_BYTES, DUPLICATE, FRESH, MAX_COUNTER, MAX_DATAGRAM, WINDOW,
                          ReplayWindow, SecureChannel, SendCounter)
from link.errors import AuthenticationError, FrameError, ReplayError
from link.keys import DirectionKey, MasterKey


def test_aes_gcm_published_vector():
    # NIST GCM test vector (McGrew & Viega, "The Galois/Counter Mode of Operation", test case 4,
    # AES-128): key feffe9928665731c6d6a8f9467308308, IV cafebabefacedbaddecaf888.
    key = bytes.fromhex("feffe9928665731c6d6a8f9467308308")
    iv = bytes.fromhex("cafebabefacedbaddecaf888")
    pt = bytes.fromhex("d9313225f88406e5a55909c5aff5269a86a7a9531534f7da2e4c303d8a318a721c3c0c95956809532fcf0e24"
                       "49a6b525b16aedf5aa0de657ba637b39")
    aad = bytes.fromhex("feedfacedeadbeeffeedfacedeadbeefabaddad2")
    expected = bytes.fromhex("42831ec2217774244b7221b784d0d49ce3aa212f2c02a4e035c17e2329aca12e21d514b25466931c7d8f6a"
                             "5aac84aa051ba30b396a0aac973d58e091" "5bc94fbc3221a5db94fae95ae7121a47")
    aead = Aead(key, iv[:4])
    counter = int.from_bytes(iv[4:], "big")
    assert aead.seal(counter, pt, aad) == expected
    assert aead.open(counter, expected, aad) == pt


UP = DirectionKey(bytes.fromhex("00112233445566778899aabbccddeeff"), bytes.fromhex("01020304"))
DOWN = DirectionKey(bytes.fromhex("ffeeddccbbaa99887766554433221100"), bytes.fromhex("0a0b0c0d"))


def _pair(n_links: int = 1):
    drone = SecureChannel(7, 0, 1, local_index=0x11111111, peer_index=0x22222222, send_key=UP, recv_key=DOWN,
                          session_id="s", n_links=n_links, created_at=0.0)
    ground = SecureChannel(0, 7, 1, local_index=0x22222222, peer_index=0x11111111, send_key=DOWN, recv_key=UP,
                           session_id="s", n_links=n_links, created_at=0.0)
    return drone, ground


def test_data_datagram_golden_bytes():
    drone, ground = _pair()
    dg = drone.seal(b"\xfd\x00")
    assert dg[:DATA_HEADER_BYTES] == bytes.fromhex(
        "02"                    # version 2
        "05"                    # type 5: data
        "01"                    # key id 1
        "07"                    # sender: drone 7
        "22222222"              # the receiver's (ground's) session index
        "0000000000000001")     # counter 1: the first datagram of the session
    nonce = UP.salt + (1).to_bytes(8, "big")
    from cryptography.hazmat.primitives.ciphers.aead import AESGCM

    assert dg[DATA_HEADER_BYTES:] == AESGCM(UP.key).encrypt(nonce, b"\xfd\x00", dg[:DATA_HEADER_BYTES])
    assert DATA_HEADER.unpack_from(dg) == (2, 5, 1, 7, 0x22222222, 1)
    status, counter, plain = ground.open(dg)
    assert (status, counter, plain) == (FRESH, 1, b"\xfd\x00")


def test_every_byte_is_authenticated():
    drone, ground = _pair()
    dg = drone.seal(b"payload")
    for k in range(len(dg)):
        bad = bytearray(dg)
        bad[k] ^= 0x01
        with pytest.raises((AuthenticationError, ReplayError)):
            ground.open(bytes(bad))
    ground.open(dg)                                              # the window was not moved by any forgery


def test_authentication_failure_has_no_detail():
    drone, ground = _pair()
    dg = bytearray(drone.seal(b"x"))
    dg[-1] ^= 1
    with pytest.raises(AuthenticationError) as exc:
        ground.open(bytes(dg))
    assert str(exc.value) == "authentication failed"


def test_replay_is_refused_and_forgeries_do_not_move_the_window():
    drone, ground = _pair()
    a, b = drone.seal(b"a"), drone.seal(b"b")
    ground.open(b)
    ground.open(a)                  # out of order but fresh: accepted
    for dg in (a, b):
        with pytest.raises(ReplayError):
            ground.open(dg)
    # A forged datagram with a huge counter must not push real traffic out of the window.
    forged = bytearray(drone.seal(b"c"))
    forged[8:16] = (2**63).to_bytes(8, "big")
    with pytest.raises(AuthenticationError):
        ground.open(bytes(forged))
    ground.open(drone.seal(b"d"))


def test_window_edges():
    w = ReplayWindow(1)
    w.commit(3, 0)
    with pytest.raises(ReplayError, match="too old"):
        w.classify(0, 0)                                   # never a counter, even inside the window
    w = ReplayWindow(1)
    w.commit(5000, 0)
    with pytest.raises(ReplayError):
        w.classify(5000, 0)
    assert w.classify(4999, 0) == FRESH
    assert w.classify(5000 - WINDOW + 1, 0) == FRESH
    with pytest.raises(ReplayError, match="too old"):
        w.classify(5000 - WINDOW, 0)
    with pytest.raises(ReplayError):
        w.classify(0, 0)
    w.commit(4999, 0)
    with pytest.raises(ReplayError, match="4999 already seen on link 0"):
        w.classify(4999, 0)


def test_a_copy_on_another_link_is_a_duplicate_once():
    w = ReplayWindow(2)
    w.commit(10, 0)
    assert w.classify(10, 1) == DUPLICATE
    w.commit(10, 1)
    for link in (0, 1):
        with pytest.raises(ReplayError):
            w.classify(10, link)
    w.commit(12, 1)                   # link 1 ahead: 12 is new, 11 unseen on both
    assert w.classify(11, 0) == FRESH and w.classify(12, 0) == DUPLICATE


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(1, 5000), st.integers(0, 1)), min_size=1, max_size=80))
def test_window_accepts_each_counter_once_per_link_and_first_copy_once(arrivals):
    w = ReplayWindow(2)
    seen: dict[int, set[int]] = {}
    for c, link in arrivals:
        try:
            status = w.classify(c, link)
        except ReplayError:
            assert link in seen.get(c, set()) or w.highest - c >= WINDOW
            continue
        assert link not in seen.get(c, set())
        assert status == (DUPLICATE if seen.get(c) else FRESH)
        w.commit(c, link)
        seen.setdefault(c, set()).add(link)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(1, MAX_COUNTER), min_size=1, max_size=20))
def test_any_jump_costs_the_window_not_the_jump(counters):
    # One jump of 2**32 used to allocate a 2**32-bit integer (1.1 GB) and shift it: the window must stay
    # WINDOW bits per link whatever the counters, and the memory a commit takes must not grow with the jump.
    w = ReplayWindow(2)
    tracemalloc.start()
    try:
        for c in sorted(counters):
            try:
                w.classify(c, 0)
            except ReplayError:
                continue
            w.commit(c, 0)
            assert w.bits.bit_length() <= 2 * WINDOW
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 64 * 1024
    assert w.highest == max(counters)


def test_loss_per_link_counts_gaps_and_forgives_reordering():
    drone, ground = _pair(n_links=2)
    dgs = [drone.seal(b"") for _ in range(6)]
    lost = []
    for k in (1, 2, 0, 5):                                 # link 1 misses counter 1 (the first), then 4 and 5
        _, counter, _ = ground.open(dgs[k], 1)
        lost.append(ground.note_link(counter, 1))
    assert lost == [1, 0, 0, 2]                            # counter 1, late: not lost twice, not counted back
    assert ground.note_link(1, 0) == 0 and ground.note_link(6, 0) == 4


def test_counters_never_wrap():
    c = SendCounter()
    assert [c.next() for _ in range(3)] == [1, 2, 3]
    c.value = MAX_COUNTER - 1
    assert c.next() == MAX_COUNTER
    with pytest.raises(OverflowError, match="new session"):
        c.next()


def test_the_largest_datagram_is_sealed_and_one_byte_more_is_refused():
    drone, ground = _pair()
    biggest = MAX_DATAGRAM - DATA_HEADER_BYTES - 16
    dg = drone.seal(bytes(biggest))
    assert len(dg) == MAX_DATAGRAM and ground.open(dg)[2] == bytes(biggest)
    with pytest.raises(FrameError, match="1401 bytes exceeds 1400") as exc:
        drone.seal(bytes(biggest + 1))
    assert exc.value.offset == MAX_DATAGRAM
    assert drone.counter.value == 1                             # a refused datagram spends no counter


def test_keys_stay_out_of_reprs():
    drone, _ = _pair()
    k = MasterKey(1, bytes(range(32)))
    for obj in (drone, k, k.derive(3), DirectionKey(b"K" * 16, b"SALT")):
        text = repr(obj)
        assert "000102" not in text and "KKKK" not in text and "SALT" not in text and "00112233" not in text
    assert repr(drone) == "SecureChannel(sender=7, peer=0, session=s, <keys hidden>)"


def test_the_protocols_numbers_are_the_documented_ones():
    # The wire format is a specification (the module docstring, docs/link-protocol.md): its numbers are literals
    # here, not read back from the code under test.
    from link import channel as ch

    assert (ch.VERSION, ch.TYPE_INIT, ch.TYPE_RESPONSE, ch.TYPE_COOKIE, ch.TYPE_HINT, ch.TYPE_DATA) == (
        2, 1, 2, 3, 4, 5)
    assert (ch.PREFIX_BYTES, DATA_HEADER_BYTES, ch.MAX_DATAGRAM, ch.GROUND_ID) == (4, 16, 1400, 0)
    assert (WINDOW, MAX_COUNTER) == (1024, 2 ** 64 - 1)
    assert FRESH != DUPLICATE


def test_the_window_is_1024_counters_and_the_counter_stops_at_two_to_the_64_minus_one():
    w = ReplayWindow(1)
    w.commit(5000, 0)
    assert w.classify(5000 - 1023, 0) == FRESH
    with pytest.raises(ReplayError, match="too old"):
        w.classify(5000 - 1024, 0)
    assert w.classify(5001, 0) == FRESH and w.classify(4999, 0) != DUPLICATE
    c = SendCounter()
    c.value = 2 ** 64 - 2
    assert c.next() == 2 ** 64 - 1
    with pytest.raises(OverflowError):
        c.next()


def test_open_defaults_to_link_0_and_a_counter_seen_again_on_a_link_skips_nothing():
    drone, ground = _pair(n_links=2)
    dg = drone.seal(b"x")
    assert ground.open(dg)[0] == FRESH                       # link 0 by default
    with pytest.raises(ReplayError, match="already seen on link 0"):
        ground.open(dg, 0)
    assert ground.open(dg, 1)[0] == DUPLICATE
    assert ground.note_link(5, 0) == 4 and ground.note_link(5, 0) == 0 and ground.note_link(4, 0) == 0
