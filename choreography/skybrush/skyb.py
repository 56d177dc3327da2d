"""The Skybrush binary show file (`.skyb`): one drone's trajectory, lights, return-home plan and events.

Layout (libskybrush `src/formats/binary.c`, `include/skybrush/formats/binary.h`;
details in `docs/skybrush.md`), little-endian throughout:

- magic ``skyb``, a version byte (1 or 2); version 2 adds a features byte,
  and with feature bit 0 an AP-CRC32 (reflected CRC-32, polynomial
  0x04C11DB7, initial value 0, no final xor) of the whole file computed with
  the four checksum bytes (offsets 6-9) set to zero;
- blocks until the end of the file: type (u8), body length (u16), body.
  Types: 1 trajectory, 2 light program, 3 comment, 4 return-home plan,
  5 yaw control, 6 event list. Readers use the first block of each type.

**Trajectory block.** A header byte (bits 0-6: coordinate scale s in mm per
unit, bit 7: yaw used), the start x, y, z (i16, times s mm) and a retired
start yaw (i16, tenths of a degree). Then segments: a header byte with two
bits per axis (x bits 0-1, y 2-3, z 4-5, yaw 6-7) giving its number of
control points 1 << bits (constant, linear, cubic Bézier, Bézier of degree
7), the duration in ms (u16), then per axis its control points after the
first (i16 each; the first is the previous segment's end). A segment's
curve is a Bézier in u = (t - t_start) / duration; segment k starts at the
sum of the earlier durations. At a boundary the earlier segment is used
(the library compares float32 seconds: ``end < t`` moves on); after the end
the last point holds with zero velocity.

**Return-home plan block.** Flags (u8, unused), scale (u8, bits 0-6),
preferred acceleration (u16, mm/s^2, not scaled; 0: none), point count
(u16), the points (3 x i16 each, times scale, mm), an entry count (u16),
then entries: a flags byte (bits 4-5 action: 0 same as before, 1 land, 2 go
above the target keeping altitude, 3 go to the target at an arrival altitude;
bit 1 a pre-delay follows, bit 0 a post-delay follows), the time since the
previous entry (varint, s), for a new action with a target its point index
(varint), for action 3 the arrival altitude (i16 x scale) and a pre-neck
height (i16 x scale) with its duration (varint, s); for actions with a target
the duration (varint, s, repeated even when the action is "same as
before"); then the delays present (varint, s). The entry that applies at
time t is the first whose time is >= t; past the last one the drone lands.

**Event list block.** 10-byte entries: time (u32 ms), type (u8, 1 pyro),
subtype (u8, the pyro channel), payload (4 bytes; 0xFFFFFFFF switches off).

**Yaw control block.** Flags (bit 0 auto yaw), a yaw offset (i16, tenths of a
degree), then (u16 ms duration, i16 change in tenths of a degree) pairs.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..showfile.model import Trajectory
from .bezier import MAX_DEGREE, bezier_eval, bezier_to_ppoly_coeffs, elevate
from .bytecode import encode_varint
from .errors import SkybrushFormatError

MAGIC = b"skyb"
BLOCK_TRAJECTORY, BLOCK_LIGHTS, BLOCK_COMMENT, BLOCK_RTH, BLOCK_YAW, BLOCK_EVENTS = 1, 2, 3, 4, 5, 6
BLOCK_NAMES = {BLOCK_TRAJECTORY: "trajectory", BLOCK_LIGHTS: "light program", BLOCK_COMMENT: "comment",
               BLOCK_RTH: "return-home plan", BLOCK_YAW: "yaw control", BLOCK_EVENTS: "event list"}
"""Name of each block type, for messages."""
FEATURE_CRC32 = 0x01
MAX_BLOCK_BYTES = 0xFFFF
"""A block's body length is a u16."""
MAX_SEGMENT_MS = 0xFFFF
"""A segment's duration is a u16 of milliseconds (65.535 s)."""
RTH_LAND, RTH_GO_ABOVE, RTH_GO_TO = 1, 2, 3
RTH_ACTIONS = {RTH_LAND: "land", RTH_GO_ABOVE: "go above target keeping altitude",
               RTH_GO_TO: "go to target at arrival altitude"}
_RTH_MAX_DURATION = 16777216


def ap_crc32(data: bytes) -> int:
    """ArduPilot's CRC-32 (reflected, polynomial 0x04C11DB7, initial 0, no final xor).

    Args:
        data: the bytes.

    Returns:
        The checksum, 0 <= crc < 2**32.
    """
    return zlib.crc32(data, 0xFFFFFFFF) ^ 0xFFFFFFFF


@dataclass(frozen=True)
class Block:
    """One block of a `.skyb` file."""

    type: int
    offset: int
    """Byte offset of the block's type byte in the file."""
    body: bytes


@dataclass(frozen=True, eq=False)
class SkybTrajectory:
    """A decoded trajectory block: Bézier segments in mm, elevated to degree 7 for evaluation."""

    scale: int
    """Coordinate unit, mm."""
    use_yaw: bool
    start_mm: np.ndarray
    """(3,) float64."""
    start_ms: np.ndarray
    """(S,) int64, segment start times."""
    duration_ms: np.ndarray
    """(S,) int64."""
    points_mm: np.ndarray
    """(S, 8, 3) float64, each axis elevated to degree 7."""
    encodings: np.ndarray
    """(S, 4) int8: per segment, the control point count of x, y, z, yaw (1, 2, 4 or 8)."""
    native_points_mm: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...] = field(default=())
    """Per segment, the control points of x, y, z as stored (start included), mm."""

    @property
    def duration_total_ms(self) -> int:
        """Total duration, ms."""
        return int(self.duration_ms.sum())

    @property
    def end_mm(self) -> np.ndarray:
        """(3,) the last point, mm."""
        return self.points_mm[-1, -1].copy() if len(self.points_mm) else self.start_mm.copy()

    def sample(self, t_s: np.ndarray, *, exact: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at times, choosing segments as libskybrush does.

        The segment and the normalised time within it are computed in float32
        seconds, exactly as in the library (so a time on a boundary belongs to
        the earlier segment). With `exact` (the default) the curve is then
        evaluated as the library evaluates it: Bézier points turned into float32
        polynomial coefficients in its order of operations, Horner's rule in
        float32, derivatives scaled by a float32 1/duration. Otherwise the
        curve is evaluated in float64 (the show model's values).

        Args:
            t_s: (T,) seconds from the trajectory's start.
            exact: mimic the library's float32 arithmetic.

        Returns:
            (pos mm, vel mm/s, acc mm/s^2), each (T, 3).
        """
        t32 = np.maximum(np.asarray(t_s, dtype=np.float32), np.float32(0.0))
        n = len(self.start_ms)
        pos = np.tile(self.end_mm, (len(t32), 1))
        vel = np.zeros((len(t32), 3))
        acc = np.zeros((len(t32), 3))
        if not n:
            return pos, vel, acc
        end32 = (self.start_ms + self.duration_ms).astype(np.float32) / np.float32(1000.0)
        k = np.searchsorted(end32, t32, side="left")            # first segment whose end >= t
        inside = k < n
        kk = np.minimum(k, n - 1)
        # The normalised time as the library computes it, in float32 (it matters late in long shows:
        # at t = 500 s a float32 second is 30 us apart); the curve is then evaluated in float64.
        start32 = self.start_ms[kk].astype(np.float32) / np.float32(1000.0)
        dur32 = self.duration_ms[kk].astype(np.float32) / np.float32(1000.0)
        tiny = dur32 <= np.float32(1e-6)
        u32 = (t32 - start32) / np.where(tiny, np.float32(1.0), dur32)
        u = np.where(tiny, 0.5, u32.astype(float))
        dur_s = dur32.astype(float)
        inv32 = np.float32(1.0) / np.where(tiny, np.float32(1.0), dur32)
        if exact:
            c0, c1, c2 = self._f32_polys()                           # (S, 8, 3) float32 each, ascending powers
            uu = np.where(tiny, np.float32(0.5), u32).astype(np.float32)
            p = _horner32(c0[kk], uu).astype(float)
            d1 = c1[kk] * inv32[:, None, None]
            v = _horner32(d1, uu).astype(float)
            d2 = _deriv32(d1) * inv32[:, None, None]
            a = _horner32(d2, uu).astype(float)
        else:
            pts = np.moveaxis(self.points_mm[kk], 1, 0)              # (8, T, 3)
            scale1 = np.where(tiny, 1.0, dur_s)[:, None]
            p = bezier_eval(pts, u)
            v = bezier_eval(pts, u, 1) / scale1
            a = bezier_eval(pts, u, 2) / scale1 ** 2
        pos = np.where(inside[:, None], p, pos)
        vel = np.where(inside[:, None], v, 0.0)
        acc = np.where(inside[:, None], a, 0.0)
        return pos, vel, acc

    def _f32_polys(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per segment: float32 coefficients (ascending) of position, its derivative, and that one's derivative.

        As libskybrush's `sb_poly_make_bezier` computes them: coefficient j of
        a degree-n curve is ``(sum_i (-1)^(i+j) x_i / i! / (j-i)!) * n! / (n-j)!``
        in float32; a linear axis is ``[x0, x1 - x0]``, a constant ``[x0]``.
        """
        cached = getattr(self, "_poly_cache", None)
        if cached is not None:
            return cached
        facs = [1, 1, 2, 6, 24, 120, 720, 5040]
        out = np.zeros((len(self.native_points_mm), MAX_DEGREE + 1, 3), dtype=np.float32)
        for k, axes in enumerate(self.native_points_mm):
            for ax, pts in enumerate(axes):
                xs = pts.astype(np.float32)
                n = len(xs) - 1
                if n == 0:
                    out[k, 0, ax] = xs[0]
                elif n == 1:
                    out[k, 0, ax] = xs[0]
                    out[k, 1, ax] = (xs[1] - xs[0]) / np.float32(1.0)
                else:
                    for j in range(n + 1):
                        coeff = np.float32(0.0)
                        sign = -1 if j % 2 else 1
                        for i in range(j + 1):
                            coeff = np.float32(coeff + np.float32(np.float32(np.float32(sign) * xs[i]) / np.float32(facs[i]))
                                               / np.float32(facs[j - i]))
                            sign = -sign
                        out[k, j, ax] = np.float32(np.float32(coeff * np.float32(facs[n])) / np.float32(facs[n - j]))
        result = (out, _deriv32(out), None)
        object.__setattr__(self, "_poly_cache", result)
        return result

    def to_trajectory(self, offset_s: float = 0.0) -> Trajectory:
        """The show model's exact piecewise polynomial (m, s; zero-length segments dropped).

        Args:
            offset_s: show time of the trajectory's start, s.

        Returns:
            A trajectory whose coefficients have up to 8 rows (degree 7).
        """
        keep = self.duration_ms > 0
        order = MAX_DEGREE + 1
        if not keep.any():
            coeffs = np.zeros((order, 1, 3))
            coeffs[-1, 0] = self.end_mm / 1000.0
            return Trajectory(np.array([offset_s, offset_s + 1.0]), coeffs)
        starts = self.start_ms[keep] / 1000.0
        durs = self.duration_ms[keep] / 1000.0
        coeffs = np.stack([bezier_to_ppoly_coeffs(p / 1000.0, h, order) for p, h in zip(self.points_mm[keep], durs)],
                          axis=1)
        breaks = np.append(starts, starts[-1] + durs[-1]) + offset_s
        return Trajectory(breaks, coeffs)


def _horner32(c: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Evaluate (T, 8, 3) float32 ascending coefficients at (T,) float32 u, in float32 (Horner's rule)."""
    out = np.zeros((c.shape[0], 3), dtype=np.float32)
    for m in range(c.shape[1] - 1, -1, -1):
        out = (out * u[:, None] + c[:, m]).astype(np.float32)
    return out


def _deriv32(c: np.ndarray) -> np.ndarray:
    """Derivative of ascending float32 coefficients (..., 8, 3): coefficient i-1 becomes i * c_i."""
    d = np.zeros_like(c)
    d[..., :-1, :] = (np.arange(1, c.shape[-2], dtype=np.float32)[:, None] * c[..., 1:, :]).astype(np.float32)
    return d


@dataclass(frozen=True)
class RthEntry:
    """One entry of a return-home plan, as stored (times and durations in whole seconds)."""

    time_s: int
    """Show time from which this entry applies (until the next entry's time), s."""
    action: int
    """`RTH_LAND`, `RTH_GO_ABOVE` or `RTH_GO_TO`."""
    target: int
    """Index of the target point (actions with a target), else 0."""
    duration_s: int
    """Duration of the move to the target, s."""
    arrival_altitude_mm: float = 0.0
    pre_neck_mm: float = 0.0
    """Climb before the move (action 3), mm."""
    pre_neck_s: int = 0
    pre_delay_s: int = 0
    post_delay_s: int = 0
    same_as_previous: bool = False
    """Stored as "same action as before" (only the duration and delays are stored)."""


@dataclass(frozen=True, eq=False)
class RthPlan:
    """A decoded return-home plan block."""

    scale: int
    max_accel_mmps2: float
    """Preferred acceleration, mm/s^2; inf when the block says none (0)."""
    points_mm: np.ndarray
    """(P, 3) float64."""
    entries: tuple[RthEntry, ...]

    def evaluate_at(self, t_s: float) -> RthEntry:
        """What a drone triggering return home at time t does (the library's rule).

        Args:
            t_s: show time, s.

        Returns:
            The first entry whose time is >= t; a plain landing at t past the
            last entry or before time 0.
        """
        if t_s >= 0:
            for e in self.entries:
                if e.time_s >= t_s:
                    return e
        return RthEntry(time_s=t_s, action=RTH_LAND, target=0, duration_s=0)


@dataclass(frozen=True)
class Event:
    """One timed event (pyro)."""

    time_ms: int
    type: int
    subtype: int
    payload: int


@dataclass(frozen=True, eq=False)
class SkybFile:
    """A decoded `.skyb` file."""

    name: str
    version: int
    features: int
    crc_ok: bool | None
    """True when a CRC was present and matched; None when the file has none."""
    blocks: tuple[Block, ...]
    trajectory: SkybTrajectory | None
    light_program: bytes | None
    rth_plan: RthPlan | None
    events: tuple[Event, ...]
    comments: tuple[str, ...]
    yaw_control: tuple[bool, int, np.ndarray] | None
    """(auto yaw, offset in tenths of a degree, (D, 2) int: duration ms and change) or None."""


def read_skyb(path: str | Path) -> SkybFile:
    """Read and check a `.skyb` file.

    Args:
        path: the file.

    Returns:
        The decoded file.

    Raises:
        SkybrushFormatError: unreadable, not a `.skyb`, an unknown version, a
            bad CRC, or a truncated or malformed block (one line naming the
            file, the block and the byte).
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise SkybrushFormatError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    return decode_skyb(data, str(path))


def decode_skyb(data: bytes, name: str = "<skyb>") -> SkybFile:
    """Decode the bytes of a `.skyb` file; see :func:`read_skyb`.

    Args:
        data: the file's bytes.
        name: the file name, for messages.
    """
    if len(data) < 5 or data[:4] != MAGIC:
        raise SkybrushFormatError(f"{name}: not a Skybrush binary show file (expected 'skyb' at byte 0, "
                                  f"got {data[:4]!r})")
    version = data[4]
    if version not in (1, 2):
        raise SkybrushFormatError(f"{name}: .skyb version {version} is not supported (versions 1 and 2 are)")
    pos = 5
    features = 0
    crc_ok = None
    if version == 2:
        if len(data) < 6:
            raise SkybrushFormatError(f"{name}: truncated header: the features byte is missing")
        features = data[5]
        pos = 6
        if features & FEATURE_CRC32:
            if len(data) < 10:
                raise SkybrushFormatError(f"{name}: truncated header: the CRC32 needs 4 bytes at byte 6, "
                                          f"{len(data) - 6} remain")
            stored = struct.unpack_from("<I", data, 6)[0]
            actual = ap_crc32(data[:6] + b"\0\0\0\0" + data[10:])
            if stored != actual:
                raise SkybrushFormatError(f"{name}: bad CRC32: the header says 0x{stored:08x}, the contents give "
                                          f"0x{actual:08x} (the file is damaged)")
            crc_ok = True
            pos = 10
    blocks = []
    while pos < len(data):
        if pos + 3 > len(data):
            raise SkybrushFormatError(f"{name}: truncated block header at byte {pos} "
                                      f"({len(data) - pos} of 3 bytes)")
        btype, length = data[pos], struct.unpack_from("<H", data, pos + 1)[0]
        if pos + 3 + length > len(data):
            raise SkybrushFormatError(f"{name}: truncated {BLOCK_NAMES.get(btype, f'type {btype}')} block at byte "
                                      f"{pos}: it declares {length} bytes, {len(data) - pos - 3} remain")
        blocks.append(Block(btype, pos, data[pos + 3:pos + 3 + length]))
        pos += 3 + length
    first = {}
    for b in blocks:
        first.setdefault(b.type, b)
    traj = _decode_trajectory(first[BLOCK_TRAJECTORY], name) if BLOCK_TRAJECTORY in first else None
    lights = first[BLOCK_LIGHTS].body if BLOCK_LIGHTS in first else None
    rth = _decode_rth(first[BLOCK_RTH], name) if BLOCK_RTH in first else None
    events = _decode_events(first[BLOCK_EVENTS], name) if BLOCK_EVENTS in first else ()
    comments = tuple(b.body.decode("utf-8", errors="replace") for b in blocks if b.type == BLOCK_COMMENT)
    yaw = _decode_yaw(first[BLOCK_YAW], name) if BLOCK_YAW in first else None
    return SkybFile(name, version, features, crc_ok, tuple(blocks), traj, lights, rth, events, comments, yaw)


def _i16(body: bytes, off: int, what: str) -> int:
    if off + 2 > len(body):
        raise SkybrushFormatError(f"{what} is truncated at byte {off} of the block")
    return struct.unpack_from("<h", body, off)[0]


def _varint(body: bytes, off: int, what: str) -> tuple[int, int]:
    value, shift = 0, 0
    while True:
        if off >= len(body):
            raise SkybrushFormatError(f"{what} is truncated at byte {off} of the block")
        b = body[off]
        off += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            if value >= 1 << 32:
                raise SkybrushFormatError(f"{what}: variable-length integer at byte {off} overflows 32 bits")
            return value, off
        if shift > 35:
            raise SkybrushFormatError(f"{what}: variable-length integer at byte {off} overflows 32 bits")


def _decode_trajectory(block: Block, name: str) -> SkybTrajectory:
    body = block.body
    where = f"{name}: trajectory block at byte {block.offset}"
    if len(body) < 9:
        raise SkybrushFormatError(f"{where}: truncated header ({len(body)} of 9 bytes)")
    scale = body[0] & 0x7F
    use_yaw = bool(body[0] & 0x80)
    start = np.array([struct.unpack_from("<h", body, 1 + 2 * k)[0] for k in range(3)], dtype=float) * scale
    off = 9
    cur = start.copy()
    starts, durs, pts, encs, native = [], [], [], [], []
    t = 0
    seg = 0
    try:
        while off < len(body):
            if off + 3 > len(body):
                raise SkybrushFormatError(f"segment {seg} header is truncated at byte {off} of the block")
            header = body[off]
            dur = struct.unpack_from("<H", body, off + 1)[0]
            off += 3
            counts = [1 << ((header >> (2 * ax)) & 3) for ax in range(4)]
            axes = []
            for ax in range(3):
                n = counts[ax]
                vals = [cur[ax]]
                for _ in range(n - 1):
                    vals.append(_i16(body, off, f"segment {seg}") * scale)
                    off += 2
                axes.append(np.array(vals))
            for _ in range(counts[3] - 1):
                _i16(body, off, f"segment {seg} (yaw)")
                off += 2
            ctrl = np.stack([elevate(a, MAX_DEGREE) for a in axes], axis=1)   # (8, 3)
            starts.append(t)
            durs.append(dur)
            pts.append(ctrl)
            encs.append(counts)
            native.append(tuple(axes))
            cur = np.array([a[-1] for a in axes])
            t += dur
            seg += 1
    except SkybrushFormatError as exc:
        raise SkybrushFormatError(f"{where}: {exc}") from None
    return SkybTrajectory(scale, use_yaw, start, np.array(starts, dtype=np.int64), np.array(durs, dtype=np.int64),
                          np.array(pts, dtype=float).reshape(-1, MAX_DEGREE + 1, 3),
                          np.array(encs, dtype=np.int8).reshape(-1, 4), tuple(native))


def _decode_rth(block: Block, name: str) -> RthPlan:
    body = block.body
    where = f"{name}: return-home plan block at byte {block.offset}"
    if len(body) < 6:
        raise SkybrushFormatError(f"{where}: truncated header ({len(body)} of 6 bytes)")
    scale = body[1] & 0x7F
    acc_raw, n_points = struct.unpack_from("<HH", body, 2)
    off = 6
    if off + 6 * n_points + 2 > len(body):
        raise SkybrushFormatError(f"{where}: {n_points} points and the entry count need {6 * n_points + 2} bytes "
                                  f"after the header, {len(body) - off} remain")
    points = np.array(struct.unpack_from(f"<{3 * n_points}h", body, off), dtype=float).reshape(-1, 3) * scale
    off += 6 * n_points
    n_entries = struct.unpack_from("<H", body, off)[0]
    off += 2
    entries = []
    t = 0
    action, target, arrival, neck, neck_s = RTH_LAND, 0, 0.0, 0.0, 0
    try:
        for i in range(n_entries):
            what = f"entry {i}"
            if off >= len(body):
                raise SkybrushFormatError(f"{what} is truncated at byte {off} of the block")
            flags = body[off]
            off += 1
            dt, off = _varint(body, off, what)
            t += dt
            encoded = (flags >> 4) & 3
            if encoded:
                action = encoded
                target, arrival, neck, neck_s = 0, 0.0, 0.0, 0
                if action in (RTH_GO_ABOVE, RTH_GO_TO):
                    target, off = _varint(body, off, what)
                    if target >= n_points:
                        raise SkybrushFormatError(f"{what}: target point {target} but the plan has {n_points} points")
                if action == RTH_GO_TO:
                    arrival = _i16(body, off, what) * scale
                    neck = _i16(body, off + 2, what) * scale
                    off += 4
                    neck_s, off = _varint(body, off, what)
            duration = 0
            if action in (RTH_GO_ABOVE, RTH_GO_TO):
                duration, off = _varint(body, off, what)
            pre = post = 0
            if flags & 0x02:
                pre, off = _varint(body, off, what)
            if flags & 0x01:
                post, off = _varint(body, off, what)
            for v in (duration, pre, post, neck_s):
                if v > _RTH_MAX_DURATION:
                    raise SkybrushFormatError(f"{what}: duration {v} s is out of range")
            entries.append(RthEntry(t, action, target, duration, arrival, neck, neck_s, pre, post, not encoded))
    except SkybrushFormatError as exc:
        raise SkybrushFormatError(f"{where}: {exc}") from None
    return RthPlan(scale, float(acc_raw) if acc_raw else float("inf"), points, tuple(entries))


def _decode_events(block: Block, name: str) -> tuple[Event, ...]:
    body = block.body
    out = []
    for off in range(0, len(body) - 9, 10):
        t, typ, sub, payload = struct.unpack_from("<IBBI", body, off)
        if typ >= 2:
            raise SkybrushFormatError(f"{name}: event list block at byte {block.offset}: event {off // 10} has "
                                      f"unknown type {typ}")
        if out and t < out[-1].time_ms:
            raise SkybrushFormatError(f"{name}: event list block at byte {block.offset}: event {off // 10} at "
                                      f"{t} ms is earlier than the one before it")
        out.append(Event(t, typ, sub, payload))
    return tuple(out)


def _decode_yaw(block: Block, name: str) -> tuple[bool, int, np.ndarray]:
    body = block.body
    if len(body) < 3:
        raise SkybrushFormatError(f"{name}: yaw control block at byte {block.offset}: truncated header")
    n = (len(body) - 3) // 4
    deltas = np.array(struct.unpack_from(f"<{2 * n}H", body, 3), dtype=np.int64).reshape(-1, 2)
    deltas[:, 1] = deltas[:, 1].astype(np.int16)
    return bool(body[0] & 1), struct.unpack_from("<h", body, 1)[0], deltas


# ----------------------------------------------------------------------------------------------- writing


@dataclass(frozen=True, eq=False)
class Segments:
    """Cubic segments to write into a trajectory block."""

    duration_ms: np.ndarray
    """(S,) int64, each 1..65535."""
    points_mm: np.ndarray
    """(S, 4, 3) float64 control points (the first equal to the previous end), mm."""


def encode_trajectory_block(start_mm: np.ndarray, segments: Segments, scale: int) -> bytes:
    """The body of a trajectory block.

    Each axis of each segment is stored as a constant when its four
    quantised control points are equal, else as a cubic Bézier. Coordinates
    are rounded to the nearest multiple of `scale` mm.

    Args:
        start_mm: (3,) start position, mm.
        segments: the segments.
        scale: coordinate unit, 1..127 mm.

    Returns:
        The block body.

    Raises:
        ValueError: a coordinate does not fit in 16 bits at this scale, or a duration is out of range.
    """
    if not 1 <= scale <= 127:
        raise ValueError(f"scale must be 1..127, got {scale}")

    def q(v: np.ndarray) -> np.ndarray:
        r = np.rint(np.asarray(v, dtype=float) / scale)
        if np.any(np.abs(r) > 32767):
            raise ValueError(f"coordinate {float(np.max(np.abs(v))):.0f} mm does not fit in 16 bits at scale {scale}")
        return r.astype(np.int64)

    out = bytearray([scale])
    s = q(start_mm)
    out += struct.pack("<hhhh", int(s[0]), int(s[1]), int(s[2]), 0)
    cur = s.copy()
    pts = q(segments.points_mm)
    for k in range(len(segments.duration_ms)):
        d = int(segments.duration_ms[k])
        if not 1 <= d <= MAX_SEGMENT_MS:
            raise ValueError(f"segment {k}: duration {d} ms is outside 1..{MAX_SEGMENT_MS}")
        header = 0
        payload = bytearray()
        for ax in range(3):
            c = pts[k, :, ax].copy()
            c[0] = cur[ax]
            if np.all(c == c[0]):
                continue
            header |= 2 << (2 * ax)
            payload += struct.pack("<hhh", int(c[1]), int(c[2]), int(c[3]))
            cur[ax] = c[3]
        out += struct.pack("<BH", header, d) + payload
    return bytes(out)


def encode_rth_block(points_mm: np.ndarray, entries: list[RthEntry], scale: int, max_accel_mmps2: float) -> bytes:
    """The body of a return-home plan block (entries in time order; each written in full, never "same as before").

    Args:
        points_mm: (P, 3) target points, mm.
        entries: the entries, with absolute times in whole seconds.
        scale: coordinate unit, 1..127 mm.
        max_accel_mmps2: preferred acceleration, mm/s^2 (0 or inf: none).

    Returns:
        The block body.
    """
    acc = 0 if not np.isfinite(max_accel_mmps2) else int(round(max_accel_mmps2))
    pts = np.rint(np.asarray(points_mm, dtype=float).reshape(-1, 3) / scale).astype(np.int64)
    if np.any(np.abs(pts) > 32767):
        raise ValueError(f"a return-home point does not fit in 16 bits at scale {scale}")
    out = bytearray(struct.pack("<BBHH", 0, scale, min(acc, 0xFFFF), len(pts)))
    for p in pts:
        out += struct.pack("<hhh", *(int(v) for v in p))
    out += struct.pack("<H", len(entries))
    t = 0
    for e in entries:
        flags = (e.action & 3) << 4 | (0x02 if e.pre_delay_s else 0) | (0x01 if e.post_delay_s else 0)
        if e.time_s < t:
            raise ValueError("return-home entries must be in time order")
        out.append(flags)
        out += encode_varint(int(e.time_s - t))
        t = e.time_s
        if e.action in (RTH_GO_ABOVE, RTH_GO_TO):
            out += encode_varint(int(e.target))
        if e.action == RTH_GO_TO:
            out += struct.pack("<hh", int(round(e.arrival_altitude_mm / scale)), int(round(e.pre_neck_mm / scale)))
            out += encode_varint(int(e.pre_neck_s))
        if e.action in (RTH_GO_ABOVE, RTH_GO_TO):
            out += encode_varint(int(e.duration_s))
        if e.pre_delay_s:
            out += encode_varint(int(e.pre_delay_s))
        if e.post_delay_s:
            out += encode_varint(int(e.post_delay_s))
    return bytes(out)


def encode_events_block(events: list[Event]) -> bytes:
    """The body of an event list block (events in time order)."""
    return b"".join(struct.pack("<IBBI", e.time_ms, e.type, e.subtype, e.payload) for e in events)


def encode_skyb(blocks: list[tuple[int, bytes]], *, version: int = 2, crc: bool = True) -> bytes:
    """A `.skyb` file from block bodies.

    Args:
        blocks: (type, body) in file order.
        version: 1 or 2.
        crc: add the CRC32 (version 2 only).

    Returns:
        The file bytes.

    Raises:
        ValueError: a block longer than 65535 bytes.
    """
    out = bytearray(MAGIC + bytes([version]))
    if version == 2:
        out.append(FEATURE_CRC32 if crc else 0)
        if crc:
            out += b"\0\0\0\0"
    for btype, body in blocks:
        if len(body) > MAX_BLOCK_BYTES:
            raise ValueError(f"{BLOCK_NAMES.get(btype, btype)} block is {len(body)} bytes, more than a .skyb block "
                             f"holds ({MAX_BLOCK_BYTES})")
        out += struct.pack("<BH", btype, len(body)) + body
    if version == 2 and crc:
        struct.pack_into("<I", out, 6, ap_crc32(bytes(out)))
    return bytes(out)
