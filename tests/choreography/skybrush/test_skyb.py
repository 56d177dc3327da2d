"""The .skyb reader and writer: libskybrush's own samples, every block, CRC and truncation errors."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from choreography.skybrush import skyb
from choreography.skybrush.errors import SkybrushFormatError
from tests.choreography.skybrush import DATA, SHARED

FIXTURES = [DATA / "every_encoding", DATA / "singapore16_drone04", SHARED / "forward_left_back",
            SHARED / "hover_3m_with_rth_plan"]


@pytest.mark.parametrize("stem", FIXTURES, ids=lambda p: p.name)
def test_samples_equal_libskybrush(stem):
    """Position, velocity, acceleration within 0.5 mm, 0.5 mm/s, 1 mm/s^2 of the library's own evaluation."""
    ref = json.loads(stem.with_suffix(".libskybrush.json").read_text())
    f = skyb.read_skyb(stem.with_suffix(".skyb"))
    assert f.trajectory.duration_total_ms == ref["duration_msec"]
    s = np.array(ref["samples"])
    p, v, a = f.trajectory.sample(s[:, 0])
    assert np.abs(p - s[:, 1:4]).max() <= 0.5
    assert np.abs(v - s[:, 4:7]).max() <= 0.5
    assert np.abs(a - s[:, 7:10]).max() <= 1.0


def test_every_encoding_fixture_has_every_encoding():
    f = skyb.read_skyb(DATA / "every_encoding.skyb")
    assert set(np.unique(f.trajectory.encodings[:, :3])) == {1, 2, 4, 8}
    assert f.trajectory.use_yaw and f.trajectory.scale == 3
    assert f.trajectory.duration_ms.max() > 65000            # a segment near the u16 limit
    assert f.version == 2 and f.crc_ok
    assert [b.type for b in f.blocks] == [1, 2, 4, 6, 5, 3]
    assert f.comments == ("every encoding",)
    auto, offset, deltas = f.yaw_control
    assert auto and offset == 450 and deltas.tolist() == [[1000, 90], [2500, -45]]


def test_float64_model_of_an_exported_file_is_within_the_tolerances():
    """The show model's exact polynomials (float64) against the library, on a file nightshow wrote."""
    stem = DATA / "singapore16_drone04"
    ref = json.loads(stem.with_suffix(".libskybrush.json").read_text())
    f = skyb.read_skyb(stem.with_suffix(".skyb"))
    s = np.array(ref["samples"])
    p, v, a = f.trajectory.sample(s[:, 0], exact=False)
    assert np.abs(p - s[:, 1:4]).max() <= 0.5
    assert np.abs(v - s[:, 4:7]).max() <= 0.5
    assert np.abs(a - s[:, 7:10]).max() <= 1.0
    tr = f.trajectory.to_trajectory()
    inside = s[:, 0] < f.trajectory.duration_total_ms / 1000 - 1e-3
    assert np.abs(tr.evaluate(s[inside, 0].astype(float)) * 1000 - s[inside, 1:4]).max() <= 0.5


@pytest.mark.parametrize("stem", [DATA / "every_encoding", SHARED / "hover_3m_with_rth_plan"], ids=lambda p: p.name)
def test_rth_plan_equals_libskybrush(stem):
    ref = json.loads(stem.with_suffix(".libskybrush.json").read_text())
    plan = skyb.read_skyb(stem.with_suffix(".skyb")).rth_plan
    assert len(plan.entries) == ref["rth_num_entries"]
    for ev in ref["rth_eval"]:
        e = plan.evaluate_at(ev["t"])
        target = plan.points_mm[e.target].tolist() if e.action != skyb.RTH_LAND else [0.0, 0.0, 0.0]
        assert (e.time_s, e.action, e.duration_s) == (ev["time_sec"], ev["action"], ev["duration_sec"]), ev
        assert target == ev["target"]
        assert (e.arrival_altitude_mm, e.pre_neck_mm, e.pre_neck_s) == (ev["arrival_altitude"], ev["pre_neck"],
                                                                         ev["pre_neck_dur"])
        assert (e.pre_delay_s, e.post_delay_s) == (ev["pre_delay"], ev["post_delay"])


def test_events_equal_libskybrush():
    ref = json.loads((DATA / "every_encoding.libskybrush.json").read_text())
    f = skyb.read_skyb(DATA / "every_encoding.skyb")
    assert [[e.time_ms, e.type, e.subtype, e.payload] for e in f.events] == ref["events"]


def test_crc_is_the_ardupilot_variant():
    assert skyb.ap_crc32(b"hello-world") == 0xDA53B3B7      # libskybrush's own test vector


def _file() -> bytes:
    return (DATA / "every_encoding.skyb").read_bytes()


def test_bad_crc_is_one_line():
    data = bytearray(_file())
    data[40] ^= 0x01
    with pytest.raises(SkybrushFormatError, match=r"bad CRC32: the header says 0x[0-9a-f]{8}, the contents give"):
        skyb.decode_skyb(bytes(data), "x.skyb")


@pytest.mark.parametrize("cut", [3, 5, 8, 12, 200, -1])
def test_truncation_is_one_line_naming_the_place(cut):
    full = _file()
    cut = cut if cut > 0 else len(full) + cut
    data = full[:cut]
    if cut > 10:  # keep the CRC right so the truncation itself is what is reported
        data = bytearray(data)
        struct.pack_into("<I", data, 6, skyb.ap_crc32(bytes(data[:6]) + b"\0\0\0\0" + bytes(data[10:])))
        data = bytes(data)
    with pytest.raises(SkybrushFormatError, match=r"x\.skyb: (truncated|not a Skybrush)") as exc:
        skyb.decode_skyb(data, "x.skyb")
    assert "\n" not in str(exc.value)


def test_truncated_segment_inside_a_block_is_reported():
    body = struct.pack("<Bhhhh", 1, 0, 0, 0, 0) + struct.pack("<BH", 0b10, 1000) + b"\x01"
    data = skyb.encode_skyb([(skyb.BLOCK_TRAJECTORY, body)])
    with pytest.raises(SkybrushFormatError, match=r"trajectory block at byte 10: segment 0 is truncated"):
        skyb.decode_skyb(data, "x.skyb")


def test_unknown_version_and_magic():
    with pytest.raises(SkybrushFormatError, match="version 3 is not supported"):
        skyb.decode_skyb(b"skyb\x03", "x.skyb")
    with pytest.raises(SkybrushFormatError, match="not a Skybrush binary show file"):
        skyb.decode_skyb(b"PK\x03\x04hello", "x.skyb")


def test_writer_round_trip_and_limits():
    pts = np.array([[[0, 0, 0], [100, 0, 50], [200, 10, 50], [300, 20, 0]],
                    [[300, 20, 0], [300, 20, 0], [300, 20, 0], [300, 20, 0]]], dtype=float)
    body = skyb.encode_trajectory_block(np.zeros(3), skyb.Segments(np.array([1000, 500]), pts), 1)
    data = skyb.encode_skyb([(skyb.BLOCK_TRAJECTORY, body)], version=1)
    tr = skyb.decode_skyb(data).trajectory
    assert tr.encodings[:, :3].tolist() == [[4, 4, 4], [1, 1, 1]]
    p, _, _ = tr.sample(np.array([0.5, 1.2, 10.0]))
    assert np.allclose(p[1], [300, 20, 0]) and np.allclose(p[2], [300, 20, 0])
    with pytest.raises(ValueError, match="does not fit in 16 bits"):
        skyb.encode_trajectory_block(np.zeros(3), skyb.Segments(np.array([1000]), pts[:1] * 200), 1)
    with pytest.raises(ValueError, match="duration 70000 ms"):
        skyb.encode_trajectory_block(np.zeros(3), skyb.Segments(np.array([70000]), pts[:1]), 1)
    with pytest.raises(ValueError, match="more than a .skyb block holds"):
        skyb.encode_skyb([(skyb.BLOCK_COMMENT, b"x" * 70000)])


def test_boundary_time_uses_the_earlier_segment_like_the_library():
    # Two linear segments with different velocities; at t = 1.0 s exactly the first one's velocity is reported.
    pts = np.array([[[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]], [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0]]],
                   dtype=float)
    pts[0, :, 0] = [0, 333, 667, 1000]
    pts[1, :, 0] = [1000, 1000, 1000, 1000]
    body = skyb.encode_trajectory_block(np.zeros(3), skyb.Segments(np.array([1000, 1000]), pts), 1)
    tr = skyb.decode_skyb(skyb.encode_skyb([(1, body)])).trajectory
    _, v, _ = tr.sample(np.array([1.0, 1.0005]))
    assert v[0, 0] > 900 and v[1, 0] == 0.0
