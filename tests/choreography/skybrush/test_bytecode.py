"""The LED bytecode: decoding against libskybrush's own player, encoding from colour keys, error paths."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from choreography.showfile.model import LightTrack
from choreography.skybrush import bytecode as bc
from choreography.skybrush.errors import SkybrushFormatError
from choreography.skybrush.skyb import read_skyb
from tests.choreography.skybrush import DATA, SHARED

FIXTURES = [DATA / "every_encoding", DATA / "singapore16_drone04", SHARED / "forward_left_back",
            SHARED / "hover_3m_with_rth_plan"]


@pytest.mark.parametrize("stem", FIXTURES, ids=lambda p: p.name)
def test_colours_equal_the_library_player_at_every_sample(stem):
    ref = json.loads(stem.with_suffix(".libskybrush.json").read_text())
    prog = read_skyb(stem.with_suffix(".skyb")).light_program
    c = np.array(ref["colors"])
    got = bc.run_program(prog).color_at(c[:, 0])
    assert np.array_equal(got, c[:, 1:])


def test_every_encoding_fixture_exercises_the_quirks():
    """Zero-length fade then a fade from the stale start, two commands in one ms, loops, wait, reset."""
    prog = read_skyb(DATA / "every_encoding.skyb").light_program
    ops = {i.opcode for i in bc.disassemble(prog)}
    assert {bc.LOOP_BEGIN, bc.LOOP_END, bc.WAIT_UNTIL, bc.RESET_CLOCK, bc.FADE_TO_GRAY, bc.SET_PYRO} <= ops
    tl = bc.run_program(prog)
    assert any("pyro" in n for n in tl.notes)
    assert tl.pyro and tl.pyro[0][1] == 1


def test_varint_round_trip_and_limits():
    for v in (0, 1, 127, 128, 300, 2 ** 21, 2 ** 32 - 1):
        r = bc._Reader(bc.encode_varint(v))
        assert r.varint() == v
    with pytest.raises(ValueError):
        bc.encode_varint(2 ** 32)


def test_unknown_opcode_names_the_byte():
    with pytest.raises(SkybrushFormatError, match="unknown opcode 0x0f at byte 3"):
        bc.run_program(bytes([bc.SET_WHITE, 10, bc.NOP, 0x0F]))


def test_a_loop_that_does_not_advance_time_is_refused():
    code = bytes([bc.SET_WHITE, 0, bc.JUMP, 0])
    with pytest.raises(SkybrushFormatError, match="does not advance"):
        bc.run_program(code)


def test_jump_outside_the_program_is_refused():
    with pytest.raises(SkybrushFormatError, match="JUMP at byte 0"):
        bc.run_program(bytes([bc.JUMP]) + bc.encode_varint(500))


def test_infinite_loop_stops_at_the_horizon():
    code = bytes([bc.LOOP_BEGIN, 0, bc.SET_WHITE]) + bc.encode_varint(5) + bytes([bc.SET_BLACK]) + \
        bc.encode_varint(5) + bytes([bc.LOOP_END])
    tl = bc.run_program(code, horizon_ms=10_000)
    assert tl.end_ms is None
    assert tl.t_ms[-1] <= 10_000 and len(tl.t_ms) >= 100
    assert tuple(tl.color_at(250)) == (255, 255, 255) and tuple(tl.color_at(150)) == (0, 0, 0)


def test_truncated_command_reads_zeros_as_the_player_does():
    tl = bc.run_program(bytes([bc.SET_COLOR, 200]))
    assert tuple(tl.color_at(0)) == (200, 0, 0)
    assert any("ends inside a command" in n for n in tl.notes)


def test_fade_is_truncated_float32_interpolation():
    code = bytes([bc.SET_COLOR, 0, 100, 255]) + bc.encode_varint(0) + \
        bytes([bc.FADE_TO_COLOR, 255, 0, 0]) + bc.encode_varint(50) + bytes([bc.END])
    tl = bc.run_program(code)
    # 1 s fade: at 333 ms the ratio is 0.333 (float32); channels truncate.
    assert tuple(tl.color_at(333)) == (84, 66, 170)
    assert tuple(tl.color_at(1000)) == (255, 0, 0) and tuple(tl.color_at(5000)) == (255, 0, 0)


def test_channel_colours_and_triggers_are_reported():
    code = bytes([bc.SET_COLOR_FROM_CHANNELS, 0, 1, 2]) + bc.encode_varint(5) + \
        bytes([bc.TRIGGERED_JUMP, 0x20]) + bc.encode_varint(0) + bytes([bc.END])
    tl = bc.run_program(code)
    assert tuple(tl.color_at(0)) == (0, 0, 0)
    assert any("signal channels" in n for n in tl.notes) and any("triggered" in n for n in tl.notes)


keys = st.lists(st.tuples(st.integers(0, 3000), st.tuples(*[st.integers(0, 255)] * 3), st.integers(0, 100)),
                min_size=1, max_size=30)


@settings(max_examples=40, deadline=None)
@given(keys)
def test_encode_then_decode_reproduces_the_track_on_the_frame_grid(raw):
    raw = sorted(raw)
    t = np.array([k[0] for k in raw]) / 50.0        # whole frames (k / 50 and ms / 1000 round alike)
    track = LightTrack(t, np.array([k[1] for k in raw], dtype=np.uint8), np.array([k[2] for k in raw]) / 50.0)
    code = bc.encode_track(track)
    tl = bc.run_program(code)
    back = tl.to_track()
    # Wherever the model and the program agree on the keys, colours agree to a level (truncation in fades).
    frames = np.arange(0, 3200 * 20, 20)
    model = track_after_encoding(track).evaluate(frames / 1000.0)
    got = tl.color_at(frames)
    assert np.abs(model - got).max() <= 1.0 + 1e-9
    assert np.abs(back.evaluate(frames / 1000.0) - got).max() <= 1.0 + 1e-9


def track_after_encoding(track: LightTrack) -> LightTrack:
    """The track as the encoder documents it: same-frame keys keep the last, fades shortened to the next key."""
    t, rgb, fade = [], [], []
    for k in range(len(track.t_s)):
        if t and abs(t[-1] - track.t_s[k]) < 1e-9:
            t.pop(), rgb.pop(), fade.pop()
        t.append(track.t_s[k]), rgb.append(track.rgb[k]), fade.append(track.fade_s[k])
    for k in range(len(t) - 1):
        fade[k] = min(fade[k], t[k + 1] - t[k])
    return LightTrack(np.array(t), np.array(rgb, dtype=np.uint8), np.array(fade))


def test_encoded_program_is_compact():
    track = LightTrack(np.array([1.0, 5.0, 9.0]), np.array([[0, 0, 0], [255, 255, 255], [80, 80, 80]], np.uint8),
                       np.array([0.0, 1.0, 0.0]))
    code = bc.encode_track(track)
    names = [bc.OPCODE_NAMES[i.opcode] for i in bc.disassemble(code)]
    assert names == ["SLEEP", "SET_BLACK", "FADE_TO_WHITE", "SLEEP", "SET_GRAY", "END"]
