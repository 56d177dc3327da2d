"""The fleet as the ground station sees it: registry, health rules, events, command tracking.

Pure logic driven by a clock passed in: the viser panels only draw what this
holds, and the tests drive it with a `ManualClock`.

Health colour of a tile (worst condition wins, paper 7.2.5):

| colour | when |
|---|---|
| grey | not heard for `LOST_AFTER_S` (2 s) |
| red | terminated, safety landing/descending, hard geofence, both GPS lost, battery critical, high-level fault, an IMU failed, RC lost, attitude or tracking limit |
| yellow | return home, soft geofence, RTK lost, battery low, GCS link lost, pre-flight not passed yet, firmware dirty or different from the fleet, loaded show differs from the GCS's |
| green | otherwise |
"""

from __future__ import annotations

from dataclasses import dataclass, field

from link import _dialect as d
from link.clock import Clock

LOST_AFTER_S = 2.0
COMMAND_TIMEOUT_S = 3.0

MODE_NAMES = {getattr(d, n): n[len("NS_MODE_"):].lower() for n in dir(d) if n.startswith("NS_MODE_")
              and n != "NS_MODE_ENUM_END" and isinstance(getattr(d, n), int)}
FLAG_NAMES = {getattr(d, n): n[len("NS_LL_"):].lower() for n in dir(d) if n.startswith("NS_LL_")
              and n != "NS_LL_FLAG_ENUM_END" and isinstance(getattr(d, n), int)}
COMMAND_NAMES = {getattr(d, n): n[len("NS_CMD_"):].lower() for n in dir(d) if n.startswith("NS_CMD_")
                 and isinstance(getattr(d, n), int) and not n.endswith("ENUM_END")}

_RED_FLAGS = (d.NS_LL_GEOFENCE_HARD | d.NS_LL_GPS_BAD | d.NS_LL_BATTERY_CRITICAL | d.NS_LL_HIGHLEVEL_FAULT
              | d.NS_LL_IMU1_BAD | d.NS_LL_IMU2_BAD | d.NS_LL_RC_LOST | d.NS_LL_ATTITUDE_LIMIT | d.NS_LL_TRACKING_ERROR)
_YELLOW_FLAGS = d.NS_LL_GEOFENCE_SOFT | d.NS_LL_RTK_LOST | d.NS_LL_BATTERY_LOW | d.NS_LL_GCS_LOST
_RED_MODES = {d.NS_MODE_TERMINATED, d.NS_MODE_SAFETY_LANDING, d.NS_MODE_SAFETY_DESCENDING}
_SEVERITY = {"grey": 3, "red": 2, "yellow": 1, "green": 0}


HISTORY = 300
"""Status samples kept per drone for the plots (30 s at 10 Hz)."""
SYNC_SAMPLES = 16
"""Time-sync exchanges kept per drone; the one with the shortest round trip gives the offset."""
CLOCK_LIMIT_S = 0.005
"""A drone whose clock is surely this far off the ground station's (beyond half the round trip) is flagged."""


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
    last_heard: float
    status: object
    """The last NS_FLEET_STATUS."""
    mode: str = "standby"
    flags: int = 0
    sync: list[tuple[float, float]] = field(default_factory=list)
    """(round trip s, offset s) of the last SYNC_SAMPLES time-sync exchanges."""
    history: list[tuple[float, ...]] = field(default_factory=list)
    """(drone UTC s, x, y, z m, vx, vy, vz m/s: the drone's estimates) of recent statuses, oldest first."""

    def clock_offset(self) -> tuple[float, float] | None:
        """(offset of the drone's clock from the ground's, s; its round trip, s) from the best exchange."""
        if not self.sync:
            return None
        rtt, offset = min(self.sync)
        return offset, rtt


@dataclass(frozen=True)
class Event:
    """One line of the event log."""

    utc_s: float
    drone: int | None
    kind: str
    """mode, failsafe, geofence, link, rejected, command."""
    text: str


@dataclass
class PendingCommand:
    """A command sent, waiting for acknowledgements."""

    seq: int
    command: str
    drones: tuple[int, ...]
    sent_at: float
    acks: dict[int, tuple[str, str]] = field(default_factory=dict)
    """Drone -> (result, reason)."""

    def state(self, now: float) -> str:
        """`done` when every drone answered, `timed out` after COMMAND_TIMEOUT_S, else `waiting`."""
        if len(self.acks) == len(self.drones):
            return "done"
        return "timed out" if now - self.sent_at > COMMAND_TIMEOUT_S else "waiting"


def health(view: DroneView, now: float, show_hash: bytes, fleet_firmware: int | None) -> tuple[str, list[str]]:
    """Colour of a tile and the reasons for it.

    Args:
        view: the drone.
        now: clock time, s.
        show_hash: first 8 bytes of the GCS's show source hash.
        fleet_firmware: the most common firmware commit of the fleet.

    Returns:
        (colour, reasons): colour in green, yellow, red, grey.
    """
    s = view.status
    reasons = []
    if now - view.last_heard > LOST_AFTER_S:
        return "grey", [f"lost: not heard for {now - view.last_heard:.1f} s"]
    red = [FLAG_NAMES[b] for b in FLAG_NAMES if s.ll_flags & b & _RED_FLAGS]
    if s.mode in _RED_MODES:
        red.insert(0, MODE_NAMES[s.mode])
    if red:
        return "red", red
    reasons = [FLAG_NAMES[b] for b in FLAG_NAMES if s.ll_flags & b & _YELLOW_FLAGS]
    if s.mode == d.NS_MODE_RETURN_HOME:
        reasons.insert(0, "return home")
    if not s.ll_flags & d.NS_LL_PREFLIGHT_OK and s.mode == d.NS_MODE_STANDBY:
        reasons.append("pre-flight not passed")
    off = view.clock_offset()
    if off is not None and abs(off[0]) - off[1] / 2 > CLOCK_LIMIT_S:
        reasons.append(f"clock {off[0] * 1000:+.1f} ms off")
    if s.firmware_dirty:
        reasons.append("firmware dirty")
    if fleet_firmware is not None and s.firmware_commit != fleet_firmware:
        reasons.append("firmware differs from the fleet")
    if bytes(s.show_hash) != show_hash:
        reasons.append("loaded show differs")
    return ("yellow", reasons) if reasons else ("green", [])


def decode_flags(flags: int) -> list[str]:
    """Names of the bits set in a low-level status word."""
    return [name for bit, name in sorted(FLAG_NAMES.items()) if flags & bit]


class FleetRegistry:
    """Drones as they are heard, their events, and commands in flight.

    Args:
        clock: the ground station's clock.
        show_hash: first 8 bytes of the show source SHA-256 the GCS flies.
        expected: drone numbers the show has.
    """

    def __init__(self, clock: Clock, show_hash: bytes, expected: int):
        self.clock = clock
        self.show_hash = show_hash
        self.expected = expected
        self.drones: dict[int, DroneView] = {}
        self.events: list[Event] = []
        self.commands: dict[int, PendingCommand] = {}
        self._lost: set[int] = set()
        self._rejected_seen = 0
        self._seq = 0

    def _event(self, drone: int | None, kind: str, text: str) -> None:
        self.events.append(Event(self.clock.utc(), drone, kind, text))

    def on_timesync(self, drone: int, t1: float, t2: float, t4: float) -> None:
        """Take a drone's TIMESYNC reply (see `sync_offset`)."""
        view = self.drones.get(drone)
        if view is None or t4 < t1:
            return
        offset, rtt = sync_offset(t1, t2, t4)
        view.sync.append((rtt, offset))
        del view.sync[:-SYNC_SAMPLES]

    def on_status(self, drone: int, msg) -> None:
        """Take an NS_FLEET_STATUS."""
        now = self.clock.now()
        view = self.drones.get(drone)
        if view is None:
            view = self.drones[drone] = DroneView(drone, now, msg)
            self._event(drone, "link", f"drone {drone} heard")
        if drone in self._lost:
            self._lost.discard(drone)
            self._event(drone, "link", f"drone {drone} heard again")
        mode = MODE_NAMES.get(msg.mode, f"mode {msg.mode}")
        if mode != view.mode:
            # Return home is a failsafe only as a precaution (the failsafe bit); after the show it is the plan.
            kind = ("failsafe" if msg.mode in _RED_MODES
                    or msg.mode == d.NS_MODE_RETURN_HOME and msg.ll_flags & d.NS_LL_FAILSAFE else "mode")
            self._event(drone, kind, f"drone {drone}: {view.mode} -> {mode}")
        new_bits = msg.ll_flags & ~view.flags
        for bit in (d.NS_LL_GEOFENCE_SOFT, d.NS_LL_GEOFENCE_HARD):
            if new_bits & bit:
                self._event(drone, "geofence", f"drone {drone}: {FLAG_NAMES[bit].replace('_', ' ')} breached")
        view.last_heard, view.status, view.mode, view.flags = now, msg, mode, msg.ll_flags
        view.history.append((msg.utc_ms / 1000.0, msg.x_mm / 1000.0, msg.y_mm / 1000.0, msg.z_mm / 1000.0,
                             msg.vx_cms / 100.0, msg.vy_cms / 100.0, msg.vz_cms / 100.0))
        del view.history[:-HISTORY]

    def on_ack(self, drone: int, msg) -> None:
        """Take an NS_COMMAND_ACK."""
        pending = self.commands.get(msg.seq)
        if pending is None:
            return
        result = {d.NS_RESULT_ACCEPTED: "accepted", d.NS_RESULT_REJECTED: "rejected",
                  d.NS_RESULT_FAILED: "failed"}.get(msg.result, str(msg.result))
        reason = msg.reason.decode(errors="replace") if isinstance(msg.reason, bytes) else str(msg.reason)
        pending.acks[drone] = (result, reason.rstrip("\0"))
        self._event(drone, "command", f"drone {drone}: {pending.command} {result}" + (f" ({reason})" if reason else ""))

    def new_command(self, command: str, drones: tuple[int, ...]) -> PendingCommand:
        """Register a command about to be sent; returns it with its sequence number."""
        self._seq = (self._seq + 1) % 65536
        cmd = PendingCommand(self._seq, command, drones, self.clock.now())
        self.commands[cmd.seq] = cmd
        self._event(None, "command", f"{command} sent to {len(drones)} drone(s)")
        return cmd

    def tick(self, rejected_total: int) -> None:
        """Periodic checks: drones gone silent, bursts of rejected packets."""
        now = self.clock.now()
        for drone, view in self.drones.items():
            if drone not in self._lost and now - view.last_heard > LOST_AFTER_S:
                self._lost.add(drone)
                self._event(drone, "link", f"drone {drone} lost: silent for {LOST_AFTER_S:g} s")
        if rejected_total - self._rejected_seen >= 10:
            self._event(None, "rejected", f"{rejected_total - self._rejected_seen} packets rejected")
        self._rejected_seen = rejected_total

    def min_separation(self) -> tuple[float, int, int] | None:
        """Closest pair among the drones heard and airborne (z above 0.5 m): (distance m, drone, drone)."""
        pts = [(n, v.history[-1][1:4]) for n, v in self.drones.items() if v.history and v.history[-1][3] > 0.5
               and self.clock.now() - v.last_heard <= LOST_AFTER_S]
        if len(pts) < 2:
            return None
        import numpy as np
        from scipy.spatial import cKDTree

        p = np.array([q for _, q in pts])
        dist, idx = cKDTree(p).query(p, k=2)
        k = int(np.argmin(dist[:, 1]))
        return float(dist[k, 1]), pts[k][0], pts[int(idx[k, 1])][0]

    def fleet_firmware(self) -> int | None:
        """The most common firmware commit among the drones heard."""
        commits = [v.status.firmware_commit for v in self.drones.values()]
        return max(set(commits), key=commits.count) if commits else None

    def tiles(self) -> list[tuple[int, str, list[str]]]:
        """(drone, colour, reasons) for every drone heard, worst first, then by number."""
        now = self.clock.now()
        fw = self.fleet_firmware()
        rows = [(n, *health(v, now, self.show_hash, fw)) for n, v in self.drones.items()]
        return sorted(rows, key=lambda r: (-_SEVERITY[r[1]], r[0]))
