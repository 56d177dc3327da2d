"""MAVLink framing: every dialect message round-trips, bad frames are sorted, signing done right."""

from __future__ import annotations

import os

import pytest

from link import _dialect as d
from link.mavlink import MavCodec, SigningState, sign_frame, verify_signed_frame

_SAMPLE = {"uint8_t": 200, "int8_t": -100, "uint16_t": 60000, "int16_t": -30000, "uint32_t": 4_000_000_000,
           "int32_t": -2_000_000_000, "uint64_t": 1_800_000_000_123, "int64_t": -5, "float": 1.5, "double": -2.25}


def _sample(msg_cls):
    values = []
    for name, ftype, length in zip(msg_cls.fieldnames, msg_cls.fieldtypes, msg_cls.array_lengths):
        if ftype == "char":
            values.append(b"refused: not armed"[: length or 1])
        elif length:
            values.append([(_SAMPLE[ftype] if "int" not in ftype else (_SAMPLE[ftype] // (k + 1))) for k in range(length)])
        else:
            values.append(_SAMPLE[ftype])
    return msg_cls(*values)


DIALECT = sorted((mid, cls) for mid, cls in d.mavlink_map.items() if 53000 <= mid < 54000)


def test_dialect_has_the_fleet_messages():
    names = {cls.msgname for _, cls in DIALECT}
    assert names == {"NS_FLEET_STATUS", "NS_TAKEOFF", "NS_ORIGIN_SYNC", "NS_FLEET_COMMAND", "NS_COMMAND_ACK", "NS_PLAN"}
    assert d.NS_LL_ARMED == 1 and d.NS_LL_ATTITUDE_LIMIT == 1 << 15     # 16-bit flag word
    assert d.NS_MODE_TERMINATED == 10


@pytest.mark.parametrize("mid, cls", DIALECT, ids=[c.msgname for _, c in DIALECT])
def test_every_dialect_message_round_trips(mid, cls):
    codec = MavCodec(9)
    msg = _sample(cls)
    frame = codec.pack(msg)
    res = codec.parse(frame)
    assert not res.rejected
    (back,) = res.messages
    assert back.get_msgId() == mid and back.get_srcSystem() == 9
    for name in cls.fieldnames:
        a, b = getattr(msg, name), getattr(back, name)
        if isinstance(a, bytes):
            b = b.encode() if isinstance(b, str) else b
            assert b.rstrip(b"\0") == a.rstrip(b"\0")
        else:
            assert a == pytest.approx(b)


def test_bad_frames_are_sorted_by_reason():
    codec = MavCodec(3)
    frame = codec.pack(d.MAVLink_ns_fleet_command_message(1, 3, d.NS_CMD_LAND))
    crc = bytearray(frame)
    crc[11] ^= 0x40
    unknown = bytearray(frame)
    unknown[7:10] = (60000).to_bytes(3, "little")
    assert codec.parse(bytes(crc)).rejected == {"bad_crc": 1}
    assert codec.parse(bytes(unknown)).rejected == {"unknown_message": 1}
    assert not codec.parse(bytes(unknown)).messages
    assert codec.parse(frame[:-4]).rejected == {"truncated": 1}
    two = codec.parse(frame + bytes(crc) + frame)
    assert len(two.messages) == 2 and two.rejected == {"bad_crc": 1}


def test_signing_round_trip_and_forged_frames_leave_the_state_alone():
    key = os.urandom(32)
    codec = MavCodec(5)
    frame = codec.pack(d.MAVLink_heartbeat_message(2, 0, 0, 0, 4, 3))
    state = SigningState()
    signed = sign_frame(frame, key, 0, 1000)
    assert verify_signed_frame(signed, key, state)
    assert not verify_signed_frame(signed, key, state)                # replay
    forged = sign_frame(frame, os.urandom(32), 0, 10**12)            # wrong key, far-future timestamp
    assert not verify_signed_frame(forged, key, state)
    assert verify_signed_frame(sign_frame(frame, key, 0, 1001), key, state)   # not locked out
    # pymavlink parses our signed frames as valid MAVLink 2.
    rx = d.MAVLink(None)
    rx.signing.secret_key = key
    rx.signing.sign_outgoing = False
    msgs = rx.parse_buffer(sign_frame(frame, key, 0, 2000))
    assert msgs and msgs[0].get_type() == "HEARTBEAT"
