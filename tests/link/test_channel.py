"""Secure channel: AES-GCM vectors, round trip, tampering, replay window, counters across restarts."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from link._aead import Aead
from link.channel import HEADER_BYTES, WINDOW, ReplayWindow, SecureChannel, SendCounter, parse_header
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


def _pair():
    m = MasterKey(1, bytes(range(32)))
    k = m.derive(7)
    drone = SecureChannel(7, 1, k.up, k.down, SendCounter())
    ground = SecureChannel(0, 1, k.down, k.up, SendCounter())
    return drone, ground


def test_round_trip_and_header():
    drone, ground = _pair()
    dg = drone.seal(b"frames")
    h = parse_header(dg)
    assert (h.version, h.key_id, h.sender) == (1, 1, 7)
    counter, plain = ground.open(dg)
    assert plain == b"frames" and counter == h.counter
    assert b"frames" not in dg                                  # encrypted, not just signed


def test_every_byte_is_authenticated():
    drone, ground = _pair()
    dg = drone.seal(b"payload")
    for k in range(len(dg)):
        bad = bytearray(dg)
        bad[k] ^= 0x01
        with pytest.raises((AuthenticationError, FrameError, ReplayError)):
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
    forged[3:11] = (2**63).to_bytes(8, "big")
    with pytest.raises(AuthenticationError):
        ground.open(bytes(forged))
    ground.open(drone.seal(b"d"))


def test_window_edges():
    w = ReplayWindow()
    w.commit(5000)
    assert not w.is_fresh(5000) and w.is_fresh(4999)
    assert w.is_fresh(5000 - WINDOW + 1) and not w.is_fresh(5000 - WINDOW)
    w.commit(4999)
    assert not w.is_fresh(4999)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(1, 5000), min_size=1, max_size=60))
def test_window_accepts_each_counter_once(counters):
    w = ReplayWindow()
    seen = set()
    for c in counters:
        fresh = w.is_fresh(c)
        if c in seen:
            assert not fresh
        if fresh:
            w.commit(c)
            seen.add(c)


def test_counters_never_repeat_across_restarts(tmp_path):
    f = tmp_path / "drone.epoch"
    first = SendCounter(f)
    a = [first.next() for _ in range(3)]
    second = SendCounter(f)                 # a restart: new epoch, written before use
    b = [second.next() for _ in range(3)]
    assert second.epoch == first.epoch + 1
    assert min(b) > max(a)
    assert f.read_text().strip() == str(second.epoch)


def test_truncated_oversized_and_unknown_version():
    drone, _ = _pair()
    dg = drone.seal(b"x")
    with pytest.raises(FrameError, match="truncated"):
        parse_header(dg[:HEADER_BYTES + 3])
    with pytest.raises(FrameError, match="exceeds"):
        parse_header(dg + bytes(2000))
    with pytest.raises(FrameError, match="version"):
        parse_header(b"\x02" + dg[1:])


def test_keys_stay_out_of_reprs():
    drone, _ = _pair()
    k = MasterKey(1, bytes(range(32)))
    for obj in (drone, k, k.derive(3), DirectionKey(b"K" * 16, b"SALT")):
        text = repr(obj)
        assert "000102" not in text and "KKKK" not in text and "SALT" not in text
