"""The fleet as the ground station sees it: registry, health states, commands and their outcomes.

Pure logic driven by a clock passed in: the dashboard only draws what this holds, and the tests
drive it with a `ManualClock`.

Each drone's state on the dashboard is one colour that means one thing (paper 7.2.5: one box per
drone, colour-coded) and one short word:

| colour | means | words |
|---|---|---|
| grey | silent: not heard for `HealthConfig.lost_after_s` | silent |
| red | a precaution (or a condition that forces one) | RTH, S-LAND, S-DESC, KILLED, GPS, BATT, RC, ... |
| yellow | a warning: the drone flies on, someone should look | RTK, fence, batt, clock, off-plan, sep, fw, show?, ... |
| blue | a planned phase or an operator's order | check, takeoff, wait, home, land, hold |
| green | nominal | ready, show, landed |

The worst condition wins; the word names it (red and yellow) or the mode (blue and green). A return
home is red only as a precaution: after the show it is the plan (blue), and after the operator's
order it is the order (blue). Every condition's reasons are kept for the alarm list
(`gcs.alarms`); the classification is cached on a 64-bit key (status word, mode, ground-side
conditions) so a fleet of 1000 costs one `np.unique` per update, not 1000 Python calls.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from operator import attrgetter, itemgetter

import numpy as np
from numpy.lib.stride_tricks import as_strided

from link import _dialect as d
from link.clock import Clock

from .orders import COMMAND_TIMEOUT_S, COMMANDS, CommandSpec, PendingCommand

MODE_NAMES = {getattr(d, n): n[len("NS_MODE_"):].lower() for n in dir(d) if n.startswith("NS_MODE_")
              and n != "NS_MODE_ENUM_END" and isinstance(getattr(d, n), int)}
FLAG_NAMES = {getattr(d, n): n[len("NS_LL_"):].lower() for n in dir(d) if n.startswith("NS_LL_")
              and n != "NS_LL_FLAG_ENUM_END" and isinstance(getattr(d, n), int)}
COMMAND_NAMES = {getattr(d, n): n[len("NS_CMD_"):].lower() for n in dir(d) if n.startswith("NS_CMD_")
                 and isinstance(getattr(d, n), int) and not n.endswith("ENUM_END")}

COLOURS = ("green", "blue", "yellow", "red", "grey")
"""Health colours, least to most severe (their index is the severity)."""
GREEN, BLUE, YELLOW, RED, GREY = range(5)

NETWORK_SIZE = 254
"""Drones one link network holds (MAVLink system ids 1..254; DESIGN: larger fleets use several networks)."""
HISTORY = 300
"""Status samples kept per drone for the plots (30 s at 10 Hz)."""
SYNC_SAMPLES = 5
"""Time-sync exchanges kept per drone (5 s at the 1 Hz heartbeat); the one with the shortest round trip
gives the offset. Few enough that a clock that jumps shows within 5 s; enough that one quick exchange
among them bounds the error by half its round trip even when most are delayed by load."""
PLAN_RELAY_M = 40.0
"""An NS_PLAN goes to the drones last reported within this of its first point: two drones at the show's
6 m/s close 24 m in the NMPC's 2 s horizon, plus the avoidance's reach (min_separation + margins)."""


@dataclass(frozen=True)
class HealthConfig:
    """Thresholds of the ground station's own checks (the drones report the rest in their status word)."""

    lost_after_s: float = 2.0
    """A drone not heard for this long is silent (20 missed statuses at 10 Hz)."""
    clock_limit_s: float = 0.005
    """A clock surely this far off the ground station's (beyond half the round trip) is a warning."""
    off_plan_m: float = 1.5
    """Distance between the reported and the planned position that is a warning, while flying the plan."""
    off_plan_for_s: float = 1.0
    """...held this long (a single sample is not an alarm)."""
    pad_tolerance_m: float = 1.5
    """A drone landed farther than this from its pad (horizontally) landed off its pad."""
    preflight_grace_s: float = 20.0
    """A drone heard this long without passing its pre-flight checks is a warning (before: `check`)."""
    fresh_s: float = 0.5
    """Positions older than this (5 missed statuses) take no part in the separation check: a drone that
    stopped reporting is not where it was."""
    separation_allowance_m: float = 0.1
    """Below `min_separation` by more than this is an alarm: the estimates are noisy to a few
    centimetres, and drones on pads exactly the minimum apart must not flap."""
    battery_empty_v: float = 21.0
    """Loaded voltage drawn as an empty battery bar (3.5 V per cell, the emulator's critical)."""
    battery_full_v: float = 25.2
    """...and as a full one (4.2 V per cell)."""
    execute_timeout_s: float = 3.0
    """An accepted command whose effect is not seen in the drone's status this long after is not executed."""
    radio_down_after_s: float = 2.0
    """A radio that received nothing this long while drones are heard is down."""
    radio_window_s: float = 5.0
    """Window over which a radio's loss is measured."""
    radio_degraded_loss: float = 0.2
    """Fraction lost over the window that makes a radio degraded."""


# Ground-side condition bits, above the 16-bit status word and the mode byte in a drone's health key.
_SHIFT_MODE = 16
SILENT = 1 << 24
CLOCK_OFF = 1 << 25
FW_DIFFERS = 1 << 26
SHOW_DIFFERS = 1 << 27
OFF_PLAN = 1 << 28
SEPARATION = 1 << 29
OFF_PAD = 1 << 30
ORDERED = 1 << 31
"""The drone's mode is the one the operator's accepted command asked for."""
LANDING_UNPLANNED = 1 << 32
"""Landing (or landed) with no precaution, before the plan's landing and not on this station's order."""
PREFLIGHT_LATE = 1 << 33
AIRBORNE = 1 << 34
"""Set with SILENT: the drone was flying when last heard."""
FW_DIRTY = 1 << 35

_M = {name: code for code, name in MODE_NAMES.items()}
_AIRBORNE_MODES = {_M[n] for n in ("takeoff", "rendezvous", "hold", "path", "return_home", "land", "safety_landing",
                                   "safety_descending", "position_hold")}


def mode_table(modes) -> np.ndarray:
    """(256,) bool, True at the given mode codes: `table[mode_array]` is `np.isin` in one lookup."""
    table = np.zeros(256, dtype=bool)
    table[list(modes)] = True
    return table


_IS_AIRBORNE = mode_table(_AIRBORNE_MODES)
_PLAN_MODES = {_M[n] for n in ("takeoff", "rendezvous", "hold", "path")}
"""Modes in which a drone flies its compiled plan (the off-plan check applies)."""

# Red: the precaution the mode is, and the words for its cause found in the status word (first match).
_PRECAUTION_WORD = {_M["terminated"]: "KILLED", _M["safety_landing"]: "S-LAND", _M["safety_descending"]: "S-DESC",
                    _M["return_home"]: "RTH", _M["land"]: "RTH"}
_PRECAUTION_TEXT = {_M["terminated"]: "motors cut", _M["safety_landing"]: "safety landing",
                    _M["safety_descending"]: "safety descending", _M["return_home"]: "return home",
                    _M["land"]: "landing after a return home"}
_CAUSES = ((d.NS_LL_GEOFENCE_HARD, "hard geofence breached"), (d.NS_LL_GPS_BAD, "GPS lost"),
           (d.NS_LL_BATTERY_CRITICAL, "battery critical"), (d.NS_LL_RC_LOST, "RC link lost"),
           (d.NS_LL_HIGHLEVEL_FAULT, "high-level autopilot fault"), (d.NS_LL_ATTITUDE_LIMIT, "attitude beyond 45 deg"),
           (d.NS_LL_TRACKING_ERROR, "tracking error over the limit"), (d.NS_LL_BATTERY_LOW, "battery low"),
           (d.NS_LL_GEOFENCE_SOFT, "soft geofence breached"), (d.NS_LL_RTK_LOST, "RTK lost"),
           (d.NS_LL_GCS_LOST, "ground station link lost"))
# Status bits that are red on their own: each forces a precaution onboard (paper 7.2.2).
_RED_FLAGS = ((d.NS_LL_GEOFENCE_HARD, "FENCE", "hard geofence breached"), (d.NS_LL_GPS_BAD, "GPS", "GPS lost"),
              (d.NS_LL_BATTERY_CRITICAL, "BATT", "battery critical"), (d.NS_LL_HIGHLEVEL_FAULT, "HL", "high-level autopilot fault"),
              (d.NS_LL_RC_LOST, "RC", "RC link lost"), (d.NS_LL_ATTITUDE_LIMIT, "ATT", "attitude beyond 45 deg"),
              (d.NS_LL_TRACKING_ERROR, "TRACK", "tracking error over the limit"))
# Status bits that are warnings: the drone flies on (or a precaution shown by its mode follows).
_YELLOW_FLAGS = ((d.NS_LL_GEOFENCE_SOFT, "fence", "soft geofence breached"), (d.NS_LL_RTK_LOST, "RTK", "RTK lost"),
                 (d.NS_LL_BATTERY_LOW, "batt", "battery low"), (d.NS_LL_GCS_LOST, "link", "hears no ground station"),
                 (d.NS_LL_IMU1_BAD, "IMU", "primary IMU failed"), (d.NS_LL_IMU2_BAD, "IMU", "secondary IMU failed"))
_MODE_WORD = {_M["standby"]: (GREEN, "ready"), _M["takeoff"]: (BLUE, "takeoff"), _M["rendezvous"]: (BLUE, "wait"),
              _M["hold"]: (BLUE, "wait"), _M["path"]: (GREEN, "show"), _M["return_home"]: (BLUE, "home"),
              _M["land"]: (BLUE, "land"), _M["landed"]: (GREEN, "landed"), _M["position_hold"]: (BLUE, "hold"),
              _M["safety_landing"]: (RED, "S-LAND"), _M["safety_descending"]: (RED, "S-DESC"),
              _M["terminated"]: (RED, "KILLED")}


@dataclass(frozen=True)
class Reason:
    """One condition of one drone."""

    kind: str
    """Stable name of the condition (an alarm's identity with the drone): `precaution`, `rtk_lost`, ..."""
    severity: int
    """GREEN..GREY."""
    word: str
    """The tile's word for it."""
    text: str
    """The cause in words: `GPS lost: safety descending`."""


@dataclass(frozen=True)
class Health:
    """A drone's state on the dashboard."""

    colour: int
    """GREEN..GREY."""
    word: str
    reasons: tuple[Reason, ...]
    """Every condition found, worst first (nominal and planned states have none)."""


def classify(key: int) -> Health:
    """The dashboard state for one health key (status word | mode << 16 | ground-side bits).

    Args:
        key: as built by `FleetRegistry.health_keys`.

    Returns:
        Colour, word and reasons.
    """
    flags, mode = key & 0xFFFF, (key >> _SHIFT_MODE) & 0xFF
    reasons: list[Reason] = []
    if key & SILENT:
        where = "in the air" if key & AIRBORNE else "on the ground"
        reasons.append(Reason("silent", RED if key & AIRBORNE else YELLOW, "silent", f"silent ({where} when last heard)"))
    ordered = bool(key & ORDERED)
    failsafe = bool(flags & d.NS_LL_FAILSAFE)
    base, word = _MODE_WORD.get(mode, (YELLOW, f"m{mode}"))          # a mode this station does not know
    precaution = mode in (_M["terminated"], _M["safety_landing"], _M["safety_descending"]) or (
        mode in (_M["return_home"], _M["land"]) and failsafe)
    if precaution:
        what = _PRECAUTION_TEXT[mode]
        if ordered:
            base, word = (RED, "KILLED") if mode == _M["terminated"] else _MODE_WORD[mode]
            what = "motors cut" if mode == _M["terminated"] else MODE_NAMES[mode].replace("_", " ")
            reasons.append(Reason("ordered", base if mode == _M["terminated"] else BLUE, word, f"{what} (operator)"))
        else:
            cause = next((text for bit, text in _CAUSES if flags & bit), None)
            if mode == _M["terminated"] and flags & d.NS_LL_IMU1_BAD and flags & d.NS_LL_IMU2_BAD:
                cause = "both IMUs failed"
            reasons.append(Reason("precaution", RED, _PRECAUTION_WORD[mode], f"{cause}: {what}" if cause else what))
    elif ordered and mode in _MODE_WORD:
        reasons.append(Reason("ordered", BLUE, word, f"{MODE_NAMES[mode].replace('_', ' ')} (operator)"))
    elif mode == _M["landed"] and failsafe:
        reasons.append(Reason("precaution_landed", YELLOW, "RTH'd", "landed after a precaution"))
    for bit, w, text in _RED_FLAGS:
        if flags & bit:
            reasons.append(Reason(FLAG_NAMES[bit], RED, w, text))
    for bit, w, text in _YELLOW_FLAGS:
        if flags & bit:
            reasons.append(Reason(FLAG_NAMES[bit], YELLOW, w, text))
    for bit, kind, w, text in ((SEPARATION, "separation", "sep", "closer than the minimum separation"),
                               (OFF_PLAN, "off_plan", "off-plan", "off its planned position"),
                               (LANDING_UNPLANNED, "landing_unplanned", "land?", "landing off-plan"),
                               (OFF_PAD, "off_pad", "off pad", "landed off its pad"),
                               (CLOCK_OFF, "clock", "clock", "clock off the ground station's"),
                               (PREFLIGHT_LATE, "preflight", "check", "pre-flight checks not passed"),
                               (FW_DIRTY, "firmware", "fw", "firmware dirty"),
                               (FW_DIFFERS, "firmware_differs", "fw", "firmware differs from the fleet"),
                               (SHOW_DIFFERS, "show", "show?", "loaded show differs from the station's")):
        if key & bit:
            reasons.append(Reason(kind, YELLOW, w, text))
    if mode == _M["standby"] and not flags & d.NS_LL_PREFLIGHT_OK and not key & PREFLIGHT_LATE:
        base, word = BLUE, "check"
    reasons.sort(key=lambda r: -r.severity)
    if key & SILENT:
        return Health(GREY, "silent", tuple(reasons))
    worst = reasons[0] if reasons else None
    if worst is not None and worst.severity > base:
        return Health(worst.severity, worst.word, tuple(reasons))
    return Health(base, word, tuple(reasons))


def tile_words() -> list[str]:
    """Every word a tile can show (the page must fit each in a tile's fixed width): the classification
    of every known mode and an unknown one at its widest, alone, as a precaution, ordered or silent, and
    of every status and ground-side bit on its own."""
    modes = sorted(MODE_NAMES) + [255]
    bits = [1 << b for b in range(16)] + [SILENT, CLOCK_OFF, FW_DIFFERS, SHOW_DIFFERS, OFF_PLAN, SEPARATION, OFF_PAD,
                                          LANDING_UNPLANNED, PREFLIGHT_LATE, FW_DIRTY]
    keys = [m << _SHIFT_MODE | extra for m in modes
            for extra in (0, d.NS_LL_FAILSAFE, ORDERED, ORDERED | d.NS_LL_FAILSAFE, SILENT, SILENT | AIRBORNE,
                          d.NS_LL_FAILSAFE | d.NS_LL_PREFLIGHT_OK, d.NS_LL_PREFLIGHT_OK)]
    keys += [m << _SHIFT_MODE | d.NS_LL_PREFLIGHT_OK | bit for m in (_M["standby"], _M["path"]) for bit in bits]
    return sorted({classify(k).word for k in keys})


def decode_flags(flags: int) -> list[str]:
    """Names of the bits set in a low-level status word."""
    return [name for bit, name in sorted(FLAG_NAMES.items()) if flags & bit]


def sync_offset(t1: float, t2: float, t4: float) -> tuple[float, float]:
    """A drone's clock offset from one two-way exchange (NTP's estimate, the reply sent on receipt).

    Args:
        t1: ground clock when the request left, s.
        t2: drone clock when it arrived (and the reply left), s.
        t4: ground clock when the reply arrived, s.

    Returns:
        (offset drone - ground, s; round trip, s). The offset is within half the round trip of the truth
        whatever the two one-way delays are.
    """
    return t2 - (t1 + t4) / 2, t4 - t1


@dataclass
class DroneView:
    """What the GCS knows of one drone."""

    drone: int
    first_heard: float
    last_heard: float
    status: object
    """The last NS_FLEET_STATUS."""
    mode: str = "standby"
    flags: int = 0
    sync: list[tuple[float, float]] = field(default_factory=list)
    """(round trip s, offset s) of the last SYNC_SAMPLES time-sync exchanges."""
    history: deque = field(default_factory=lambda: deque(maxlen=HISTORY))
    """The last HISTORY statuses, oldest first."""
    ordered: frozenset = frozenset()
    """Modes the operator's last accepted flight command asked for (empty once the drone left them)."""
    awaiting: list = field(default_factory=list)
    """Sequence numbers of accepted commands whose effect has not been seen yet."""

    def clock_offset(self) -> tuple[float, float] | None:
        """(offset of the drone's clock from the ground's, s; its round trip, s) from the best exchange."""
        if not self.sync:
            return None
        rtt, offset = min(self.sync)
        return offset, rtt

    def samples(self) -> np.ndarray:
        """(T, 7) float64: drone UTC s, x, y, z m, vx, vy, vz m/s (its estimates) of the kept statuses."""
        rec = status_records(list(self.history)) if len(self.history) >= 2 else None
        if rec is not None:                            # as the link parsed them: read from their frames at once
            return np.column_stack([rec["utc_ms"] / 1000.0, rec["x_mm"] / 1000.0, rec["y_mm"] / 1000.0,
                                    rec["z_mm"] / 1000.0, rec["vx_cms"] / 100.0, rec["vy_cms"] / 100.0,
                                    rec["vz_cms"] / 100.0])
        return np.array([(m.utc_ms / 1000.0, m.x_mm / 1000.0, m.y_mm / 1000.0, m.z_mm / 1000.0,
                          m.vx_cms / 100.0, m.vy_cms / 100.0, m.vz_cms / 100.0) for m in self.history]).reshape(-1, 7)


@dataclass(frozen=True)
class Event:
    """One line of the event log."""

    utc_s: float
    drone: int | None
    kind: str
    """mode, failsafe, geofence, link, rejected, command, alarm."""
    text: str


_FIELD_NAMES = ("mode", "ll_flags", "x_mm", "y_mm", "z_mm", "battery_mv", "utc_ms", "tracking_error_mm",
                "firmware_commit", "firmware_dirty")
_FW_COLUMN = 8
"""The firmware's columns (commit, dirty) of the status table, written only when they change."""
_FIELD_GETTERS = tuple(attrgetter(name) for name in _FIELD_NAMES[:_FW_COLUMN])
_STATUS_FIELDS = attrgetter(*_FIELD_NAMES[:_FW_COLUMN])
BATCH_AT_LEAST = 128
"""`FleetRegistry.on_statuses` takes smaller batches one status at a time."""
_ROWS_AT_ONCE = 64
"""Up to this many statuses are converted as rows in one call (fewer numpy calls); beyond, a column at a
time (numpy's conversion of many small tuples costs more than one pass per field)."""
_GEOFENCE_BITS = d.NS_LL_GEOFENCE_SOFT | d.NS_LL_GEOFENCE_HARD
_STATUS_OF = attrgetter("status")
_HEARD_OF = attrgetter("last_heard")
_FRAME_OF = attrgetter("_msgbuf")


def _wire_dtype(cls) -> np.dtype:
    """A message's payload as numpy reads it: its fields in wire order (pymavlink's `native_format`)."""
    np_type = {"Q": "<u8", "q": "<i8", "I": "<u4", "i": "<i4", "H": "<u2", "h": "<i2", "B": "u1", "b": "i1",
               "f": "<f4", "d": "<f8"}
    fields = [(name, np_type[c], (n,)) if n > 1 else (name, np_type[c])
              for name, c, n in zip(cls.ordered_fieldnames, cls.native_format.decode()[1:], cls.lengths)]
    dtype = np.dtype(fields)
    assert dtype.itemsize == cls.unpacker.size, "the dialect's NS_FLEET_STATUS layout is not the one read here"
    return dtype


STATUS_WIRE = _wire_dtype(d.MAVLink_ns_fleet_status_message)
"""NS_FLEET_STATUS's payload: one record of this structured dtype per message."""
_MAV2_HEADER = 10
_MAV2_STX = 0xFD
_HEAD_BYTES = np.arange(3)
_KEEP = (np.arange(STATUS_WIRE.itemsize)[None, :] < np.arange(STATUS_WIRE.itemsize + 1)[:, None]).astype(np.uint8)
"""Row p: 1 for the first p bytes of a record, 0 after."""


def status_records(msgs) -> np.ndarray | None:
    """The fields of NS_FLEET_STATUS messages as the link parsed them, decoded all at once from their
    MAVLink 2 frames (`_msgbuf`, the bytes pymavlink parsed them from, CRC checked) with numpy.

    A frame's payload loses its trailing zero bytes on the wire (MAVLink 2); they are put back here.
    This replaces one attribute read per field and message (eight passes over a batch) by one pass
    that collects the frames.

    Args:
        msgs: NS_FLEET_STATUS messages.

    Returns:
        (M,) records of `STATUS_WIRE`, or None when some message carries no whole MAVLink 2 frame (one
        built in this process and never packed). A message changed after it was framed is read as it was
        framed: the link hands over the messages it parsed and nothing changes them.
    """
    m = len(msgs)
    frames = list(map(_FRAME_OF, msgs))
    lens = np.fromiter(map(len, frames), dtype=np.int64, count=m)
    if m == 0 or lens.min() < _MAV2_HEADER + 2:
        return None
    size = STATUS_WIRE.itemsize
    data = np.frombuffer(b"".join(frames) + bytes(size), dtype=np.uint8)
    starts = np.cumsum(lens) - lens
    head = data[starts[:, None] + _HEAD_BYTES]                 # (M, 3): STX, payload length, incompat flags
    plen = head[:, 1].astype(np.int64)
    # A MAVLink 2 frame each, whole (13 signature bytes when signed), its payload no longer than a record.
    if ((head[:, 0] != _MAV2_STX) | (lens != _MAV2_HEADER + plen + 2 + 13 * (head[:, 2] & 1))
            | (plen > size)).any():
        return None
    # Each payload's bytes, as many as a record takes from where it starts, then what lies past its own
    # length (the next frame's header) zeroed: the trailing zeros MAVLink 2 strips.
    payload = as_strided(data, (len(data) - size + 1, size), (1, 1), writeable=False)[starts + _MAV2_HEADER]
    payload *= _KEEP[plen]
    return payload.view(STATUS_WIRE).reshape(m)


class FleetRegistry:
    """Drones as they are heard, their health, and commands in flight.

    Args:
        clock: the ground station's clock.
        show_hash: first 8 bytes of the show source SHA-256 the GCS flies.
        expected: drone numbers the show has (1..expected).
        config: thresholds.
    """

    def __init__(self, clock: Clock, show_hash: bytes, expected: int, config: HealthConfig = HealthConfig()):
        self.clock = clock
        self.show_hash = show_hash
        self._show_hash_list = list(show_hash)
        self.expected = expected
        self.config = config
        self.drones: dict[int, DroneView] = {}
        self.events: list[Event] = []
        self.commands: dict[int, PendingCommand] = {}
        self.schedule: tuple[float, float] | None = None
        """(t1, t2) UTC of the take-off the fleet accepted, or None."""
        self._lost: set[int] = set()
        self._rejected_seen = 0
        self._seq = 0
        self._open: set[int] = set()
        """Sequence numbers of commands some drone has not answered yet, before their deadline."""
        self._fw_or_show_changed = True
        self._fleet_fw: int | None = None
        self._health_cache: dict[int, Health] = {}
        # Per drone (index drone - 1), kept as statuses and events arrive so that an update's arrays
        # and health keys are built without a Python loop over the fleet's views.
        self._table = np.zeros((expected, len(_FIELD_NAMES)), dtype=np.int64)
        """The last status's fields (`_STATUS_FIELDS`), one row per drone."""
        self._pending: dict[int, DroneView] = {}
        """Rows of `_table` (drone - 1) -> the view of a drone heard since the last `arrays()`: its last
        status is written into the table there, a column at a time for every such drone at once (taking
        a status in stores the message and compares a few fields; nothing is converted per status)."""
        self._heard_at = np.zeros(expected)
        self._first_at = np.zeros(expected)
        self._hash_table = np.zeros((expected, 8), dtype=np.uint8)
        """The show hash of each drone's last status (`_fw_changed` writes it when it changes)."""
        self._view_at: list[DroneView | None] = [None] * expected
        """Each drone's view (index drone - 1), None before it is heard."""
        self._known = np.zeros(expected + 1, dtype=bool)
        """Index drone: heard (index 0 and numbers beyond the show stay False)."""
        self._awaits = np.zeros(expected, dtype=bool)
        self._awaiting: set[int] = set()
        """Drones with an accepted command whose effect is awaited (`DroneView.awaiting` not empty)."""
        self._clock_off = np.zeros(expected, dtype=bool)
        """The drone's clock surely beyond `clock_limit_s` (from its best time-sync exchange)."""
        self._show_bad = np.zeros(expected, dtype=bool)
        self._static = np.zeros(expected, dtype=np.int64)
        self._static_stale = True
        self._ordered: set[int] = set()
        """Drones with an operator's order (`DroneView.ordered` not empty)."""
        self._nums: np.ndarray = np.zeros(0, dtype=int)
        self._first_rows = True
        """`_nums` is 1..M."""
        self.mode_changes = 0
        """Counts the mode changes heard (what a command's line shows may have moved)."""

    def _event(self, drone: int | None, kind: str, text: str) -> None:
        self.events.append(Event(self.clock.utc(), drone, kind, text))

    def note(self, kind: str, text: str) -> None:
        """Log an event the link did not bring (the dashboard's own, such as a refused connection)."""
        self._event(None, kind, text)

    # ------------------------------------------------------------------ ingest

    def on_timesync(self, drone: int, t1: float, t2: float, t4: float) -> None:
        """Take a drone's TIMESYNC reply (see `sync_offset`)."""
        view = self.drones.get(drone)
        if view is None or t4 < t1:
            return
        offset, rtt = sync_offset(t1, t2, t4)
        view.sync.append((rtt, offset))
        del view.sync[:-SYNC_SAMPLES]
        best_rtt, best = min(view.sync)
        off = abs(best) - best_rtt / 2 > self.config.clock_limit_s
        if off != self._clock_off[drone - 1]:
            self._clock_off[drone - 1] = off
            self._static_stale = True

    def on_status(self, drone: int, msg) -> None:
        """Take an NS_FLEET_STATUS (cheap: it runs for every drone at 10 Hz; its fields go into the fleet's
        arrays at the next `arrays()`, for every drone heard at once)."""
        now = self.clock.now()
        view = self.drones.get(drone)
        if view is None:
            if not 1 <= drone <= self.expected:
                return                                   # not a drone of this show
            view = self.drones[drone] = DroneView(drone, now, now, msg)
            self._view_at[drone - 1] = view
            self._known[drone] = True
            self._fw_changed(drone, msg)
            self._first_at[drone - 1] = now
            self._nums = np.array(sorted(self.drones), dtype=int)
            self._first_rows = bool(self._nums[-1] == len(self._nums))
            self._event(drone, "link", f"drone {drone} heard")
        else:
            prev = view.status
            if (msg.firmware_commit != prev.firmware_commit or msg.firmware_dirty != prev.firmware_dirty
                    or msg.show_hash != prev.show_hash):
                self._fw_changed(drone, msg)
        if self._lost and drone in self._lost:
            self._lost.discard(drone)
            self._event(drone, "link", f"drone {drone} heard again")
        if msg.mode != view.status.mode or view.mode == "standby" and not view.history:
            self._mode_changed(view, msg)
        flags = msg.ll_flags
        if flags & ~view.flags & _GEOFENCE_BITS:
            new_bits = flags & ~view.flags
            for bit in (d.NS_LL_GEOFENCE_SOFT, d.NS_LL_GEOFENCE_HARD):
                if new_bits & bit:
                    self._event(drone, "geofence", f"drone {drone}: {FLAG_NAMES[bit].replace('_', ' ')} breached")
        view.last_heard, view.status, view.flags = now, msg, flags
        view.history.append(msg)
        self._pending[drone - 1] = view
        if view.awaiting:
            self._check_effects(view, msg, now)

    def on_statuses(self, drones, msgs) -> None:
        """Take a batch of NS_FLEET_STATUS messages as the link parsed them, as `on_status` would one by one
        in turn, at the cost of a few numpy calls and one assignment per drone.

        The last status of each drone already heard is taken at once: its fields decoded from the frames
        (`status_records`) and compared with the table's (the previous status) for what needs words (a
        mode change, a geofence breached, a new firmware or show, a drone heard again, an awaited
        effect). Earlier statuses of a drone in the same batch, a drone heard for the first time, or
        messages without their frame (built in this process) go through `on_status`, and so does a
        batch of fewer than BATCH_AT_LEAST (the numpy calls' own cost is then more than the Python calls').

        Args:
            drones: drone number of each message.
            msgs: the messages, oldest first.
        """
        m = len(msgs)
        if m == 0:
            return
        if m < BATCH_AT_LEAST:
            for n, msg in zip(drones, msgs):
                self.on_status(n, msg)
            return
        nums = np.fromiter(drones, dtype=np.int64, count=m)
        # Each drone's last status in the batch (a drone may have sent two between updates): the earlier
        # ones first, one by one.
        idx = np.sort(m - 1 - np.unique(nums[::-1], return_index=True)[1])
        if len(idx) < m:
            earlier = np.ones(m, dtype=bool)
            earlier[idx] = False
            for i in np.nonzero(earlier)[0].tolist():
                self.on_status(int(nums[i]), msgs[i])
        # A drone heard for the first time (or a number not of this show) one by one too.
        known = self._known[np.where((nums[idx] >= 1) & (nums[idx] <= self.expected), nums[idx], 0)]
        if not known.all():
            for i in idx[~known].tolist():
                self.on_status(int(nums[i]), msgs[i])
            idx = idx[known]
        if len(idx) < m:
            nums = nums[idx]
            msgs = [msgs[i] for i in idx.tolist()]
        if len(msgs) == 0:
            return
        rec = status_records(msgs)
        if rec is None:
            for n, msg in zip(nums.tolist(), msgs):
                self.on_status(n, msg)
            return
        self._write_pending()
        now = self.clock.now()
        rows = nums - 1
        old = self._table[rows]
        mode, flags = rec["mode"].astype(np.int64), rec["ll_flags"].astype(np.int64)
        views = self._views_of(rows)
        # A new firmware or show (the same test as `on_status`'s).
        fw_new = ((rec["firmware_commit"] != old[:, _FW_COLUMN]) | (rec["firmware_dirty"] != old[:, _FW_COLUMN + 1])
                  | (rec["show_hash"] != self._hash_table[rows]).any(axis=1))
        for i in np.nonzero(fw_new)[0].tolist():
            self._fw_changed(int(nums[i]), msgs[i])
        if self._lost:
            for n in sorted(self._lost.intersection(nums.tolist())):
                self._lost.discard(n)
                self._event(n, "link", f"drone {n} heard again")
        for i in np.nonzero(mode != old[:, 0])[0].tolist():
            self._mode_changed(views[i], msgs[i])
        breached = flags & ~old[:, 1] & _GEOFENCE_BITS
        for i in np.nonzero(breached)[0].tolist():
            for bit in (d.NS_LL_GEOFENCE_SOFT, d.NS_LL_GEOFENCE_HARD):
                if breached[i] & bit:
                    n = int(nums[i])
                    self._event(n, "geofence", f"drone {n}: {FLAG_NAMES[bit].replace('_', ' ')} breached")
        for view, msg, f in zip(views, msgs, flags.tolist()):
            view.last_heard, view.status, view.flags = now, msg, f
            view.history.append(msg)
        # The common batch: every drone once, in order (a slice, not a gather, per column).
        at = slice(0, len(rows)) if rows[0] == 0 and rows[-1] == len(rows) - 1 and (np.diff(rows) > 0).all() else rows
        cols = self._table
        for j, name in enumerate(_FIELD_NAMES[:_FW_COLUMN]):
            cols[at, j] = rec[name]
        self._heard_at[at] = now
        if self._awaiting:
            for i in np.nonzero(self._awaits[rows])[0].tolist():
                self._check_effects(views[i], msgs[i], now)

    def _views_of(self, rows: np.ndarray) -> list:
        """The views of the drones at these rows (drone - 1), all heard."""
        if len(rows) == 1:
            return [self._view_at[int(rows[0])]]
        return list(itemgetter(*rows.tolist())(self._view_at))

    def _fw_changed(self, drone: int, msg) -> None:
        """A drone's firmware or loaded show is new (or it is new): the fleet's firmware and the show check
        are worked out again at the next update."""
        self._fw_or_show_changed = True
        self._table[drone - 1, _FW_COLUMN:] = (msg.firmware_commit, msg.firmware_dirty)
        self._hash_table[drone - 1] = list(msg.show_hash)

    def _set_ordered(self, view: DroneView, modes: frozenset) -> None:
        view.ordered = modes
        if modes:
            self._ordered.add(view.drone)
        else:
            self._ordered.discard(view.drone)

    def _mode_changed(self, view: DroneView, msg) -> None:
        self.mode_changes += 1
        mode = MODE_NAMES.get(msg.mode, f"mode {msg.mode}")
        if view.ordered and msg.mode not in view.ordered:
            self._set_ordered(view, frozenset())
        if mode != view.mode:
            # Return home is a failsafe only as a precaution (the failsafe bit); after the show it is the plan.
            kind = ("failsafe" if msg.mode in (_M["terminated"], _M["safety_landing"], _M["safety_descending"])
                    or msg.mode == _M["return_home"] and msg.ll_flags & d.NS_LL_FAILSAFE else "mode")
            if view.ordered:
                kind = "mode"
            self._event(view.drone, kind, f"drone {view.drone}: {view.mode} -> {mode}")
        view.mode = mode

    def _check_effects(self, view: DroneView, msg, now: float) -> None:
        keep = []
        for seq in view.awaiting:
            cmd = self.commands.get(seq)
            if cmd is None:
                continue
            spec = cmd.spec
            if (spec.modes and msg.mode in spec.modes) or (spec.flag and msg.ll_flags & spec.flag):
                cmd.executed[view.drone] = now
            else:
                keep.append(seq)
        view.awaiting = keep
        self._awaits[view.drone - 1] = bool(keep)
        if not keep:
            self._awaiting.discard(view.drone)

    def near(self, sender: int, point: tuple[float, float, float], radius_m: float = PLAN_RELAY_M) -> list[int]:
        """The drones an NS_PLAN from `sender` starting at `point` is relayed to.

        Args:
            sender: the drone whose prediction it is (not sent back to it).
            point: the prediction's first point, m, show frame.
            radius_m: drones last reported further away than this do not get it.

        Returns:
            Drone numbers, sorted.
        """
        p = np.asarray(point, dtype=float)
        out = []
        for n, view in self.drones.items():
            if n == sender:
                continue
            q = np.array([view.status.x_mm, view.status.y_mm, view.status.z_mm], dtype=float) / 1000.0
            if float(np.linalg.norm(q - p)) <= radius_m:
                out.append(n)
        return sorted(out)

    def on_ack(self, drone: int, msg) -> None:
        """Take an NS_COMMAND_ACK: adopt what an accepted command changes, and nothing for a rejected one."""
        pending = self.commands.get(msg.seq)
        if pending is None or drone not in pending.drones:
            return
        result = {d.NS_RESULT_ACCEPTED: "accepted", d.NS_RESULT_REJECTED: "rejected",
                  d.NS_RESULT_FAILED: "failed"}.get(msg.result, str(msg.result))
        reason = msg.reason.decode(errors="replace") if isinstance(msg.reason, bytes) else str(msg.reason)
        reason = reason.rstrip("\0")
        if drone in pending.acks:
            return                                        # a repeated answer changes nothing
        pending.acks[drone] = (result, reason)
        self._event(drone, "command", f"drone {drone}: {pending.command} {result}" + (f" ({reason})" if reason else ""))
        view = self.drones.get(drone)
        spec = pending.spec
        if result != "accepted":
            if view is not None and spec.ordered and view.ordered == spec.modes and view.status.mode not in spec.modes:
                self._set_ordered(view, frozenset())      # the order did not happen: nothing changes here
            return
        now = self.clock.now()
        pending.accepted_at[drone] = now
        if pending.schedule is not None and self.schedule != pending.schedule:
            self.schedule = pending.schedule
            self._event(None, "command", "take-off scheduled: t1 %.3f, t2 %.3f (UTC)" % pending.schedule)
        if view is None:
            return
        if spec.ordered:
            self._set_ordered(view, spec.modes)
        if pending.observable:
            if (spec.modes and view.status.mode in spec.modes and pending.command != "takeoff") or (
                    spec.flag and view.status.ll_flags & spec.flag):
                pending.executed[drone] = now              # already showing: e.g. the pre-flight passed
            else:
                view.awaiting.append(pending.seq)
                self._awaits[drone - 1] = True
                self._awaiting.add(drone)

    def new_command(self, command: str, drones: tuple[int, ...], schedule: tuple[float, float] | None = None,
                    effect_after: float | None = None) -> PendingCommand:
        """Register a command about to be sent; returns it with its sequence number.

        Args:
            command: a name of COMMANDS.
            drones: the drones it goes to.
            schedule: (t1, t2) UTC of a take-off: the station adopts it only once a drone accepts.
            effect_after: clock time from which its effect is due (default now).
        """
        self._seq = self._seq % 65535 + 1
        now = self.clock.now()
        cmd = PendingCommand(self._seq, command, tuple(drones), now, schedule=schedule,
                             effect_after=now if effect_after is None else effect_after)
        self.commands[cmd.seq] = cmd
        self._open.add(cmd.seq)
        if cmd.spec.ordered:
            # Provisionally the operator's order from now: the drone's status may show the new mode
            # before its acknowledgement arrives, and that must not look like a precaution.
            for n in drones:
                if n in self.drones:
                    self._set_ordered(self.drones[n], cmd.spec.modes)
        if len(self.commands) > 256:                       # keep the recent ones (sequence numbers wrap)
            for seq in sorted(self.commands, key=lambda s: self.commands[s].sent_at)[:-256]:
                del self.commands[seq]
        self._event(None, "command", f"{command} sent to {len(drones)} drone(s)")
        return cmd

    def due_repeats(self) -> list[tuple[int, tuple[int, ...]]]:
        """The commands to send again now, each to its drones that have not answered (`PendingCommand.repeat_due`,
        the repeats counted); a drone that never answered goes to the event log once.

        Returns:
            [(sequence number, drones)], oldest command first.
        """
        now = self.clock.now()
        out = []
        for seq in list(self._open):
            cmd = self.commands.get(seq)
            if cmd is None or len(cmd.acks) == len(cmd.drones):
                self._open.discard(seq)
                continue
            again = cmd.repeat_due(now)
            if again:
                out.append((seq, again))
            if now - cmd.sent_at > COMMAND_TIMEOUT_S:
                self._open.discard(seq)
                silent = [n for n in cmd.drones if n not in cmd.acks]
                self._event(None, "command", f"{cmd.command}: never answered by {len(silent)} drone(s) "
                                             f"({', '.join(map(str, silent[:12]))}{', ...' if len(silent) > 12 else ''})"
                                             f" after {cmd.rounds} repeat(s)")
        return sorted(out, key=lambda x: self.commands[x[0]].sent_at)

    def tick(self, rejected_total: int) -> None:
        """Periodic checks: drones gone silent, bursts of rejected packets."""
        now = self.clock.now()
        for drone, view in self.drones.items():
            if drone not in self._lost and now - view.last_heard > self.config.lost_after_s:
                self._lost.add(drone)
                self._event(drone, "link", f"drone {drone} lost: silent for {self.config.lost_after_s:g} s")
        if rejected_total - self._rejected_seen >= 10:
            self._event(None, "rejected", f"{rejected_total - self._rejected_seen} packets rejected")
        self._rejected_seen = rejected_total

    # ------------------------------------------------------------------ fleet arrays

    def fleet_firmware(self) -> int | None:
        """The most common firmware commit among the drones heard."""
        if self._fw_or_show_changed:
            commits = [v.status.firmware_commit for v in self.drones.values()]
            self._fleet_fw = max(set(commits), key=commits.count) if commits else None
        return self._fleet_fw

    def arrays(self) -> dict[str, np.ndarray]:
        """The last status of every drone heard, as arrays in drone order.

        Returns:
            `drone` (M,) int; `mode`, `flags` (M,) int64; `p` (M, 3) m; `battery_v`, `utc_s`, `error_m`,
            `age_s` (time since heard) (M,) float64; `fw` (M,) int64; `dirty` (M,) bool.
        """
        self._write_pending()
        nums = self._nums
        # Drones 1..M heard (the usual case): the table's first rows, a slice rather than a gather.
        at = slice(0, len(nums)) if self._first_rows else nums - 1
        flat = self._table[at].copy()
        now = self.clock.now()
        return {"drone": nums, "mode": flat[:, 0], "flags": flat[:, 1], "p": flat[:, 2:5] / 1000.0,
                "battery_v": flat[:, 5] / 1000.0, "utc_s": flat[:, 6] / 1000.0, "error_m": flat[:, 7] / 1000.0,
                "age_s": now - self._heard_at[at], "fw": flat[:, 8], "dirty": flat[:, 9] > 0}

    def _write_pending(self) -> None:
        """Write the statuses `on_status` took since the last call into the table."""
        if self._pending:
            m = len(self._pending)
            rows = np.fromiter(self._pending.keys(), dtype=np.intp, count=m)
            views = self._pending.values()
            self._heard_at[rows] = np.fromiter(map(_HEARD_OF, views), dtype=float, count=m)
            msgs = list(map(_STATUS_OF, views))
            if m <= _ROWS_AT_ONCE:
                self._table[rows, :_FW_COLUMN] = np.array(list(map(_STATUS_FIELDS, msgs)), dtype=np.int64)
            else:
                for j, get in enumerate(_FIELD_GETTERS):         # a column of every status at once
                    self._table[rows, j] = np.fromiter(map(get, msgs), dtype=np.int64, count=m)
            self._pending.clear()

    def _static_bits(self) -> np.ndarray:
        """(expected,) int64 per drone: the ground-side bits that change only when a status brings a new
        firmware or show, or a time-sync exchange moves a clock across its bound (firmware dirty or
        differing from the fleet's, show differing, clock off), worked out again only then."""
        if self._fw_or_show_changed or self._static_stale:
            fw = self.fleet_firmware()
            if self._fw_or_show_changed:
                self._show_bad[:] = False
                for v in self.drones.values():
                    self._show_bad[v.drone - 1] = list(v.status.show_hash) != self._show_hash_list
                self._fw_or_show_changed = False
            t = self._table
            bits = (np.where(t[:, _FW_COLUMN + 1] > 0, FW_DIRTY, 0) | np.where(self._show_bad, SHOW_DIFFERS, 0)
                    | np.where(self._clock_off, CLOCK_OFF, 0))
            if fw is not None:
                bits |= np.where(t[:, _FW_COLUMN] != fw, FW_DIFFERS, 0)
            self._static, self._static_stale = bits.astype(np.int64), False
        return self._static

    def health_keys(self, a: dict[str, np.ndarray], ground_bits: np.ndarray) -> np.ndarray:
        """Each drone's health key: status word | mode << 16 | ground-side bits (see `classify`).

        Args:
            a: `arrays()`.
            ground_bits: (M,) int64 bits the caller found (separation, off-plan, off pad, ...).
        """
        cfg = self.config
        mode = a["mode"]
        key = a["flags"] | (mode << _SHIFT_MODE) | ground_bits
        silent = a["age_s"] > cfg.lost_after_s
        if silent.any():
            key |= np.where(silent, SILENT, 0)
            key |= np.where(silent & _IS_AIRBORNE[mode & 0xFF], AIRBORNE, 0)
        idx = a["drone"] - 1
        key |= self._static_bits()[idx]
        standby = mode == _M["standby"]
        if standby.any():
            late = (standby & ~(a["flags"] & d.NS_LL_PREFLIGHT_OK).astype(bool)
                    & (self.clock.now() - self._first_at[idx] > cfg.preflight_grace_s))
            key |= np.where(late, PREFLIGHT_LATE, 0)
        if self._ordered:
            # The operator's orders: a few drones, or the whole fleet after a fleet command.
            pos = {n: i for i, n in enumerate(a["drone"].tolist())}
            for n in self._ordered:
                v, i = self.drones[n], pos.get(n)
                if i is not None and v.status.mode in v.ordered:
                    key[i] |= ORDERED
        return key

    def health(self, keys: np.ndarray) -> tuple[np.ndarray, list[Health]]:
        """Classify every key once per distinct value.

        Returns:
            ((M,) int colour codes, [Health] per drone).
        """
        colours, states, inv = self.health_states(keys)
        return colours, [states[i] for i in inv.tolist()]

    def health_states(self, keys: np.ndarray) -> tuple[np.ndarray, list[Health], np.ndarray]:
        """Classify every key once per distinct value, without a per-drone list.

        Returns:
            ((M,) int colour codes, [Health] per distinct key, (M,) int index of each drone's into it).
        """
        uniq, inv = np.unique(keys, return_inverse=True)
        inv = inv.reshape(-1)
        states = []
        for k in uniq.tolist():
            h = self._health_cache.get(k)
            if h is None:
                h = self._health_cache[k] = classify(k)
                if len(self._health_cache) > 4096:
                    self._health_cache.clear()
            states.append(h)
        colours = np.array([h.colour for h in states], dtype=np.int64)[inv]
        return colours, states, inv
