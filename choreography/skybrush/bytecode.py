"""The Skybrush LED light program: a small bytecode, decoded into colour keys and encoded from them.

The format is defined by libskybrush (`src/lights/commands.h`,
`commands.cpp`, `executor.cpp`, `bytecode_player.h`, `transition.h`) and
documented in `docs/skybrush.md`. A program is a byte string of commands; a
command is one opcode byte and its arguments. Durations are unsigned
variable-length integers (seven bits per byte, least significant first, the
top bit set on every byte but the last) counting 20 ms frames, the LED
update period. The program starts at time 0 with the LEDs black and runs
forward:

- `SET_*` commands set a colour at once and then wait their duration;
- `FADE_TO_*` commands fade linearly from the colour the last transition
  started from (normally the current colour) over their duration;
- `SLEEP` waits, `WAIT_UNTIL` waits until a time on the program clock,
  `RESET_CLOCK` puts the program clock's zero at the current time;
- `LOOP_BEGIN n` ... `LOOP_END` repeats n times (0: forever; four levels at
  most), `JUMP` continues at a byte address;
- `END` (also what reading past the end yields) stops: the colour stays.

What a show on the ground cannot reproduce is decoded and reported, never
silently dropped: colours taken from signal channels (black without a
signal source, as in the library), triggered jumps (they need an external
signal and never fire here) and pyro channel commands.

Colours during a fade are computed exactly as the library computes them:
the progress is a float32 ratio of integer milliseconds and each channel is
``first + (second - first) * progress`` in float32, truncated to an integer.
At an instant where several zero-length commands start, the library's
player shows the state after the first of them; :meth:`Timeline.color_at`
does the same.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..showfile.model import LightTrack
from .errors import SkybrushFormatError

FRAME_MS = 20
"""Duration unit of the bytecode: one LED update, 20 ms (50 Hz)."""

END, NOP, SLEEP, WAIT_UNTIL = 0x00, 0x01, 0x02, 0x03
SET_COLOR, SET_GRAY, SET_BLACK, SET_WHITE = 0x04, 0x05, 0x06, 0x07
FADE_TO_COLOR, FADE_TO_GRAY, FADE_TO_BLACK, FADE_TO_WHITE = 0x08, 0x09, 0x0A, 0x0B
LOOP_BEGIN, LOOP_END, RESET_CLOCK = 0x0C, 0x0D, 0x0E
SET_COLOR_FROM_CHANNELS, FADE_TO_COLOR_FROM_CHANNELS = 0x10, 0x11
JUMP, TRIGGERED_JUMP, SET_PYRO, SET_PYRO_ALL = 0x12, 0x13, 0x14, 0x15

OPCODE_NAMES = {
    END: "END", NOP: "NOP", SLEEP: "SLEEP", WAIT_UNTIL: "WAIT_UNTIL", SET_COLOR: "SET_COLOR",
    SET_GRAY: "SET_GRAY", SET_BLACK: "SET_BLACK", SET_WHITE: "SET_WHITE", FADE_TO_COLOR: "FADE_TO_COLOR",
    FADE_TO_GRAY: "FADE_TO_GRAY", FADE_TO_BLACK: "FADE_TO_BLACK", FADE_TO_WHITE: "FADE_TO_WHITE",
    LOOP_BEGIN: "LOOP_BEGIN", LOOP_END: "LOOP_END", RESET_CLOCK: "RESET_CLOCK",
    SET_COLOR_FROM_CHANNELS: "SET_COLOR_FROM_CHANNELS", FADE_TO_COLOR_FROM_CHANNELS: "FADE_TO_COLOR_FROM_CHANNELS",
    JUMP: "JUMP", TRIGGERED_JUMP: "TRIGGERED_JUMP", SET_PYRO: "SET_PYRO", SET_PYRO_ALL: "SET_PYRO_ALL",
}
"""Mnemonic of every opcode."""

_ARGS = {
    # opcode: (plain byte arguments, ends with a varint)
    END: (0, False), NOP: (0, False), SLEEP: (0, True), WAIT_UNTIL: (0, True), SET_COLOR: (3, True),
    SET_GRAY: (1, True), SET_BLACK: (0, True), SET_WHITE: (0, True), FADE_TO_COLOR: (3, True),
    FADE_TO_GRAY: (1, True), FADE_TO_BLACK: (0, True), FADE_TO_WHITE: (0, True), LOOP_BEGIN: (1, False),
    LOOP_END: (0, False), RESET_CLOCK: (0, False), SET_COLOR_FROM_CHANNELS: (3, True),
    FADE_TO_COLOR_FROM_CHANNELS: (3, True), JUMP: (0, True), SET_PYRO: (1, False), SET_PYRO_ALL: (1, False),
}
_SETS = (SET_COLOR, SET_GRAY, SET_BLACK, SET_WHITE, SET_COLOR_FROM_CHANNELS)
_FADES = (FADE_TO_COLOR, FADE_TO_GRAY, FADE_TO_BLACK, FADE_TO_WHITE, FADE_TO_COLOR_FROM_CHANNELS)
_MAX_LOOP_DEPTH = 4
_MAX_STEPS = 20_000_000
_MAX_STEPS_WITHOUT_TIME = 100_000
_BLACK = (0, 0, 0)
_WHITE = (255, 255, 255)


def encode_varint(value: int) -> bytes:
    """Unsigned variable-length integer: seven bits a byte, least significant first.

    Args:
        value: 0 <= value < 2**32.

    Returns:
        The encoded bytes.
    """
    if value < 0 or value >= 1 << 32:
        raise ValueError(f"varint out of range: {value}")
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


class _Reader:
    """Reads a program the way the player's byte store does: past the end, every byte is END (0)."""

    def __init__(self, code: bytes):
        self.code = code
        self.pos = 0
        self.overran = -1

    def byte(self) -> int:
        if self.pos < len(self.code):
            b = self.code[self.pos]
            self.pos += 1
            return b
        if self.overran < 0:
            self.overran = self.pos
        self.pos += 1
        return END

    def varint(self) -> int:
        value, shift = 0, 0
        while True:
            b = self.byte()
            value |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                return value & 0xFFFFFFFF
            if shift > 63:
                raise SkybrushFormatError(f"light program: variable-length integer at byte {self.pos} does not end")


@dataclass(frozen=True)
class Instruction:
    """One decoded command, for listings."""

    address: int
    """Byte offset of the opcode."""
    opcode: int
    args: tuple[int, ...]
    """Byte arguments, then the varint (durations in frames, addresses in bytes)."""

    def describe(self) -> str:
        """`SET_COLOR 255 0 0 +40 frames` style text."""
        name = OPCODE_NAMES.get(self.opcode, f"0x{self.opcode:02x}")
        n_bytes, has_varint = _ARGS.get(self.opcode, (0, False))
        parts = [str(a) for a in self.args[:n_bytes]]
        if has_varint and len(self.args) > n_bytes:
            v = self.args[n_bytes]
            if self.opcode in (JUMP,):
                parts.append(f"@{v}")
            elif self.opcode == WAIT_UNTIL:
                parts.append(f"until {v * FRAME_MS / 1000:g} s")
            else:
                parts.append(f"{v * FRAME_MS / 1000:g} s")
        return f"{self.address:6d}  {name} {' '.join(parts)}".rstrip()


def disassemble(code: bytes) -> list[Instruction]:
    """The commands of a program in byte order (not execution order), up to the first END.

    Args:
        code: the program bytes.

    Returns:
        One instruction per command.

    Raises:
        SkybrushFormatError: an unknown opcode.
    """
    r = _Reader(code)
    out = []
    while r.pos < len(code):
        addr = r.pos
        op = r.byte()
        if op == TRIGGERED_JUMP:
            params = r.byte()
            args: tuple[int, ...] = (params, r.varint()) if params & 0x30 else (params,)
        elif op in _ARGS:
            n_bytes, has_varint = _ARGS[op]
            args = tuple(r.byte() for _ in range(n_bytes)) + ((r.varint(),) if has_varint else ())
        else:
            raise SkybrushFormatError(f"light program: unknown opcode 0x{op:02x} at byte {addr}")
        out.append(Instruction(addr, op, args))
        if op == END:
            break
    return out


@dataclass(frozen=True, eq=False)
class Timeline:
    """A program executed: every colour command with its start time, as the player sees them.

    Command k starts at `t_ms[k]`: a set shows `end_rgb[k]` from then on; a
    fade goes from `start_rgb[k]` to `end_rgb[k]` over `dur_ms[k]`.
    """

    t_ms: np.ndarray
    """(M,) int64, ms from program start, non-decreasing."""
    dur_ms: np.ndarray
    """(M,) int64, ms (0 for a set)."""
    start_rgb: np.ndarray
    """(M, 3) int64, the colour a fade starts from."""
    end_rgb: np.ndarray
    """(M, 3) int64, 0-255."""
    is_fade: np.ndarray
    """(M,) bool."""
    end_ms: int | None
    """When the program reached END, or None when it ran past the horizon."""
    command_t_ms: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """(C,) int64, start time of every command executed, in execution order."""
    event_command: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """(M,) int64, index into `command_t_ms` of each colour command."""
    pyro: tuple[tuple[int, int], ...] = ()
    """(t_ms, channel bits after the command) for every pyro command."""
    notes: tuple[str, ...] = field(default=())
    """What the program does that a show on the ground cannot reproduce."""

    def color_at(self, t_ms: np.ndarray | int) -> np.ndarray:
        """The colour the library's player shows at integer millisecond times.

        Args:
            t_ms: (T,) or scalar, ms from program start (negative: black).

        Returns:
            (T, 3) or (3,) int64, 0-255.
        """
        t = np.atleast_1d(np.asarray(t_ms, dtype=np.int64))
        out = np.zeros((len(t), 3), dtype=np.int64)
        if not len(self.t_ms):
            return out if np.ndim(t_ms) else out[0]
        # The player runs every command that starts before t and, of those starting at t, only the first.
        cmd = self.command_t_ms
        n_before = np.searchsorted(cmd, t, side="left")
        at = np.minimum(n_before, len(cmd) - 1)
        n_run = n_before + (cmd[at] == t)
        k = np.searchsorted(self.event_command, n_run, side="left") - 1
        ok = k >= 0
        kk = np.maximum(k, 0)
        end = self.end_rgb[kk]
        fade = self.is_fade[kk] & ok
        dur = self.dur_ms[kk]
        elapsed = (t - self.t_ms[kk]).astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(dur > 0, elapsed / dur.astype(np.float32), np.float32(1.0))
        ratio = np.minimum(ratio, np.float32(1.0)).astype(np.float32)
        start = self.start_rgb[kk].astype(np.float32)
        mixed = start + (end.astype(np.float32) - start) * ratio[:, None]
        mixed = np.trunc(np.clip(mixed, 0, 255)).astype(np.int64)
        out = np.where(fade[:, None], mixed, end)
        out = np.where(ok[:, None], out, 0)
        return out if np.ndim(t_ms) else out[0]

    def to_track(self, offset_s: float = 0.0) -> LightTrack:
        """The colour keys of the show model (a set is a key without fade; a fade is a key with one).

        Keys that change nothing are dropped. During a fade the model
        interpolates in float64 where the library truncates, so the two may
        differ by one level between keys; at keys they agree.

        Args:
            offset_s: added to every time (the program's 0 in show time), s.

        Returns:
            The light track.
        """
        t, rgb, fade = [], [], []
        shown = np.zeros(3, dtype=np.int64)
        for k in range(len(self.t_ms)):
            if k + 1 < len(self.t_ms) and self.t_ms[k + 1] == self.t_ms[k] and self.dur_ms[k] == 0:
                continue                                   # overridden in the same millisecond
            target = self.end_rgb[k]
            if np.array_equal(target, shown) and (not self.is_fade[k] or np.array_equal(self.start_rgb[k], shown)):
                continue
            t.append(offset_s + self.t_ms[k] / 1000.0)
            rgb.append(target)
            fade.append(self.dur_ms[k] / 1000.0 if self.is_fade[k] else 0.0)
            shown = target
        return LightTrack(np.asarray(t, dtype=float), np.asarray(rgb, dtype=np.uint8).reshape(-1, 3),
                          np.asarray(fade, dtype=float))


def run_program(code: bytes, horizon_ms: int = 24 * 3600 * 1000, name: str = "light program") -> Timeline:
    """Execute a program forward in time, as libskybrush's executor does, and record every colour command.

    Args:
        code: the program bytes.
        horizon_ms: stop once the program clock passes this (programs that
            loop forever), ms.
        name: what to call the program in messages (e.g. the file and drone).

    Returns:
        The timeline.

    Raises:
        SkybrushFormatError: an unknown opcode, a jump outside the program, or
            a program that loops without its clock advancing.
    """
    r = _Reader(code)
    wake = 0          # absolute ms at which the next command runs
    reset = 0         # absolute ms of the program clock's zero
    cumulative = 0    # program-clock ms of all durations so far
    color = _BLACK
    trans_start = _BLACK
    pending_fade_end: tuple[int, tuple[int, int, int]] | None = None
    loops: list[list[int]] = []   # [start address, iterations left plus one]
    pyro_bits = 0
    events: list[tuple[int, int, tuple, tuple, bool]] = []
    event_cmd: list[int] = []
    cmd_t: list[int] = []
    pyro: list[tuple[int, int]] = []
    notes: list[str] = []
    seen_notes: set[str] = set()

    def note(text: str) -> None:
        if text not in seen_notes:
            seen_notes.add(text)
            notes.append(f"{name}: {text}")

    def read_color(op: int) -> tuple[int, int, int]:
        """The colour argument of a set or fade command (colours from channels are black)."""
        if op in (SET_COLOR, FADE_TO_COLOR):
            return (r.byte(), r.byte(), r.byte())
        if op in (SET_GRAY, FADE_TO_GRAY):
            g = r.byte()
            return (g, g, g)
        if op in (SET_COLOR_FROM_CHANNELS, FADE_TO_COLOR_FROM_CHANNELS):
            r.byte(), r.byte(), r.byte()
            note("takes colours from signal channels (shown black: there is no signal source)")
            return _BLACK
        return _BLACK if op in (SET_BLACK, FADE_TO_BLACK) else _WHITE

    def delay() -> int:
        nonlocal cumulative, wake
        duration = r.varint() * FRAME_MS
        cumulative += duration
        wake = max(wake, reset + cumulative)
        return duration

    end_ms: int | None = None
    if not code:
        return Timeline(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3), np.int64),
                        np.zeros((0, 3), np.int64), np.zeros(0, bool), 0)
    stalled, last_now = 0, -1
    for _ in range(_MAX_STEPS):
        now = wake
        if now > horizon_ms:
            break
        stalled = stalled + 1 if now == last_now else 0
        last_now = now
        if stalled > _MAX_STEPS_WITHOUT_TIME:
            raise SkybrushFormatError(f"{name}: runs {_MAX_STEPS_WITHOUT_TIME} commands without its clock passing "
                                      f"{now / 1000:.2f} s (a loop that does not advance time)")
        if pending_fade_end is not None and now >= pending_fade_end[0]:
            # The transition is stepped to its end before the next command runs.
            trans_start = pending_fade_end[1]
            pending_fade_end = None
        addr = r.pos
        op = r.byte()
        cmd_t.append(now)
        if op == END:
            end_ms = now
            break
        if op in _SETS:
            c = read_color(op)
            delay()
            color = trans_start = c
            events.append((now, 0, c, c, False))
            event_cmd.append(len(cmd_t) - 1)
        elif op in _FADES:
            c = read_color(op)
            delay()
            duration = wake - now
            events.append((now, duration, trans_start, c, True))
            event_cmd.append(len(cmd_t) - 1)
            color = c
            if duration > 0:
                pending_fade_end = (now + duration, c)
            # A fade of zero length jumps to its colour but, as in the library, leaves the
            # start of the next fade where it was.
        elif op == SLEEP:
            delay()
        elif op == WAIT_UNTIL:
            deadline = r.varint() * FRAME_MS
            wake = max(wake, reset + deadline)
            cumulative = max(0, wake - reset)
        elif op == NOP:
            pass
        elif op == RESET_CLOCK:
            reset = now
            cumulative = 0
        elif op == LOOP_BEGIN:
            iterations = r.byte()
            if len(loops) < _MAX_LOOP_DEPTH:
                loops.append([r.pos, iterations])
            else:
                note(f"loop at byte {addr} is nested deeper than {_MAX_LOOP_DEPTH} levels (ignored, as the player does)")
        elif op == LOOP_END:
            if loops:
                top = loops[-1]
                if top[1] == 0:
                    r.pos = top[0]
                elif top[1] == 1:
                    loops.pop()
                else:
                    top[1] -= 1
                    r.pos = top[0]
        elif op == JUMP:
            target = r.varint()
            if target >= len(code) + 1:
                raise SkybrushFormatError(f"{name}: JUMP at byte {addr} to byte {target}, beyond the program "
                                          f"({len(code)} bytes)")
            r.pos = target
            loops.clear()
        elif op == TRIGGERED_JUMP:
            params = r.byte()
            if params & 0x30:
                r.varint()
            note("has triggered jumps (they need an external signal and never fire here)")
        elif op == SET_PYRO:
            mask = r.byte()
            pyro_bits = (pyro_bits | (mask & 0x7F)) if mask & 0x80 else (pyro_bits & ~mask & 0x7F)
            pyro.append((now, pyro_bits))
            note("has pyro commands (kept out: nightshow flies lights only)")
        elif op == SET_PYRO_ALL:
            pyro_bits = r.byte() & 0x7F
            pyro.append((now, pyro_bits))
            note("has pyro commands (kept out: nightshow flies lights only)")
        else:
            raise SkybrushFormatError(f"{name}: unknown opcode 0x{op:02x} at byte {addr}")
    else:
        raise SkybrushFormatError(f"{name}: more than {_MAX_STEPS} commands before {horizon_ms / 1000:.0f} s")
    if r.overran >= 0:
        note(f"ends inside a command at byte {r.overran} (the missing bytes read as 0, as in the player)")
    if end_ms is None and wake <= horizon_ms:
        end_ms = wake
    m = len(events)
    return Timeline(
        t_ms=np.array([e[0] for e in events], dtype=np.int64).reshape(m),
        dur_ms=np.array([e[1] for e in events], dtype=np.int64).reshape(m),
        start_rgb=np.array([e[2] for e in events], dtype=np.int64).reshape(m, 3),
        end_rgb=np.array([e[3] for e in events], dtype=np.int64).reshape(m, 3),
        is_fade=np.array([e[4] for e in events], dtype=bool).reshape(m),
        end_ms=end_ms, command_t_ms=np.array(cmd_t, dtype=np.int64), event_command=np.array(event_cmd, dtype=np.int64),
        pyro=tuple(pyro), notes=tuple(notes))


def _color_command(fade: bool, rgb: tuple[int, int, int]) -> bytes:
    """The shortest opcode and colour bytes for a set or fade to `rgb`."""
    r, g, b = rgb
    if rgb == _BLACK:
        return bytes([FADE_TO_BLACK if fade else SET_BLACK])
    if rgb == _WHITE:
        return bytes([FADE_TO_WHITE if fade else SET_WHITE])
    if r == g == b:
        return bytes([FADE_TO_GRAY if fade else SET_GRAY, r])
    return bytes([FADE_TO_COLOR if fade else SET_COLOR, r, g, b])


def encode_track(track: LightTrack, *, offset_s: float = 0.0) -> bytes:
    """A program that plays a show model light track, on the 20 ms grid of the bytecode.

    Key times and fades are rounded to whole frames (at most 10 ms off);
    keys that fall in the same frame keep the last; a fade longer than the
    gap to the next key is shortened to it. Before the first key the LEDs are
    black, as in the model.

    Args:
        track: the keys.
        offset_s: show time of the program's 0 (a program starts when its
            drone's show starts), s.

    Returns:
        The bytecode, ending with END.
    """
    frames = np.rint((np.asarray(track.t_s, dtype=float) - offset_s) * 1000.0 / FRAME_MS).astype(np.int64)
    fades = np.rint(np.asarray(track.fade_s, dtype=float) * 1000.0 / FRAME_MS).astype(np.int64)
    keys = []
    for k in range(len(frames)):
        f = max(int(frames[k]), 0)
        if keys and keys[-1][0] >= f:
            keys.pop()                                   # same frame: the later key wins
        keys.append((f, tuple(int(c) for c in track.rgb[k]), int(fades[k])))
    out = bytearray()
    if keys and keys[0][0] > 0:
        out += bytes([SLEEP]) + encode_varint(keys[0][0])
    for k, (f, rgb, fade) in enumerate(keys):
        gap = keys[k + 1][0] - f if k + 1 < len(keys) else None
        if gap is not None:
            fade = min(fade, gap)
        if fade > 0:
            out += _color_command(True, rgb) + encode_varint(fade)
            if gap is not None and gap > fade:
                out += bytes([SLEEP]) + encode_varint(gap - fade)
        else:
            out += _color_command(False, rgb) + encode_varint(gap or 0)
    out.append(END)
    return bytes(out)
