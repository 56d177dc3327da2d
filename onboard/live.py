"""Live mode: one emulated drone on the real (or an accelerated) clock, speaking the encrypted link.

It steps the same `Fleet` code as batch mode with one drone, sends
NS_FLEET_STATUS at 10 Hz and HEARTBEAT at 1 Hz on every link, and answers
NS_TAKEOFF (UTC times in ms, paper 6.4), NS_ORIGIN_SYNC (6.1.1) and
NS_FLEET_COMMAND (pre-flight check, arm, land, return home, terminate, abort)
addressed to it or to everyone with an NS_COMMAND_ACK. The GCS counts as
heard on every authenticated datagram; 10 s of silence while flying makes
the drone return home.

Every command the drone accepts is audited: its flight log and its report
list it once as `{utc, command, session, seq}` (`commands_accepted`; the
refused ones with their reason in `commands_refused`), whatever the link
does: a retransmission of a command already answered (the same sequence
number from the same ground process, even in a new session) is answered
again, not obeyed again, and nothing recorded in another session can reach
it. The drone locks its key file
while it runs; errors its sockets report are counted, logged and printed.
"""

from __future__ import annotations

import asyncio
import functools
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

from choreography.showfile import Show
from link import _dialect as d
from link.clock import Clock, ScaledClock, SystemClock
from link.errors import KeyFileError
from link.keys import load_drone, lock_key
from link.udp import DroneEndpoint

from .flightlog import FlightLog
from .vehicle import MODES, Fleet, FleetConfig

PLAN_POINTS = 20
"""Points of an NS_PLAN (its first as millimetres, the rest as centimetre offsets from it)."""

WAKE_S = 0.06
"""Wall time between wakes of the live loop on a fast clock (12 control steps a wake at 4x).

Sixteen drone processes on two cores share the caches: a process that has just woken runs its steps
slower than a warm loop (0.14 ms a step), so fewer, longer bursts cost less. `bench/live_bursts.py`, 16
processes at 4x, three runs: 0.28-0.33 ms a step waking every step, 0.24-0.31 every 20 ms, 0.20-0.26 every
60 ms (1.28x to 1.43x less than every step)."""
CATCH_UP_STEPS = 25
"""Most steps per burst; a drone further behind yields to its event loop, then carries on."""

_MODE_CODE = {name: getattr(d, f"NS_MODE_{name.upper()}") for name in MODES}
COMMAND_NAMES = {getattr(d, n): n[len("NS_CMD_"):].lower() for n in dir(d)
                 if n.startswith("NS_CMD_") and not n.endswith("ENUM_END") and isinstance(getattr(d, n), int)}
"""NS_COMMAND value -> the audit's name (land, return_home, terminate, abort, takeoff, origin_sync, ...)."""
ANSWERED = 64
"""Commands remembered per drone to answer a retransmission without obeying it twice."""
_REPO = Path(__file__).resolve().parents[1]


@functools.lru_cache(maxsize=1)
def firmware_version() -> tuple[int, bool]:
    """(first 8 hex digits of the source commit as an int, dirty flag); (0, True) outside a checkout."""
    try:
        head = subprocess.run(["git", "-C", str(_REPO), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(_REPO), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip() != ""
        return int(head[:8], 16), dirty
    except (OSError, subprocess.SubprocessError, ValueError):
        return 0, True


def plan_message(b, dt_s: float, system_id: int | None = None):
    """The NS_PLAN carrying a broadcast (`onboard.nmpc.fleet.Broadcast`) over the link.

    Args:
        b: the broadcast: its drone, UTC, (N, 3) positions from t0 + dt and its flags.
        dt_s: the interval between its points, s.
        system_id: the drone's MAVLink system id on its network, carried as `drone` (default: `b.drone`,
            the same on network 1).

    Returns:
        An NS_PLAN message (at most PLAN_POINTS points).
    """
    q = np.asarray(b.positions, dtype=float)[:PLAN_POINTS]
    first = np.round(q[0] * 1000).astype(np.int64)
    deltas = np.clip(np.round((q[1:] - q[0]) * 100), -32767, 32767).astype(int).ravel().tolist()
    deltas += [0] * (3 * (PLAN_POINTS - 1) - len(deltas))
    flags = (1 if b.right_of_way else 0) | (2 if b.off_plan else 0)
    return d.MAVLink_ns_plan_message(int(round(b.t0_utc * 1000)), int(first[0]), int(first[1]), int(first[2]), deltas,
                                     b.drone if system_id is None else system_id, len(q), int(round(dt_s * 100)),
                                     flags)


def plan_broadcast(msg, horizon: int, dt_s: float, drone: int | None = None):
    """A received NS_PLAN as a `Broadcast` of `horizon` points (extended at its last velocity), or None.

    Args:
        msg: the NS_PLAN.
        horizon: points the receiver's avoidance works with.
        dt_s: its sampling time; a plan sampled otherwise is not used (None).
        drone: the sender's show drone number (default `msg.drone`, a system id: the same on network 1).
    """
    from .nmpc.fleet import Broadcast

    if msg.dt_cs != int(round(dt_s * 100)) or not 1 <= msg.points <= PLAN_POINTS:
        return None
    first = np.array([msg.x_mm, msg.y_mm, msg.z_mm], dtype=float) / 1000.0
    rest = np.asarray(msg.deltas_cm, dtype=float).reshape(-1, 3)[:msg.points - 1] / 100.0
    q = np.vstack([first, first + rest])
    if len(q) < horizon:
        step = q[-1] - q[-2] if len(q) > 1 else np.zeros(3)
        q = np.vstack([q, q[-1] + np.arange(1, horizon - len(q) + 1)[:, None] * step])
    return Broadcast(int(msg.drone if drone is None else drone), msg.t0_utc_ms / 1000.0, q[:horizon], bool(msg.flags & 1), bool(msg.flags & 2))


class LiveDrone:
    """One drone's live loop state: the emulation, the link and the command handling.

    Args:
        show: compiled show.
        drone: drone number.
        keys_file: the drone's key file.
        ground: the GCS's (host, port) per link.
        config: emulation configuration (its faults apply as in batch mode).
        clock: the drone's clock.
        state_dir: for the flight log (None: no log); created 0700.
        bind_host: local address of the drone's sockets (None: all interfaces).
        warn: where socket errors are printed (default stderr).

    Raises:
        KeyFileError: the key file is bad or another running process uses it.
    """

    def __init__(self, show: Show, drone: int, keys_file: str | Path, ground: list[tuple[str, int]],
                 config: FleetConfig, clock: Clock, state_dir: str | Path | None = None,
                 bind_host: str | None = None, warn: Callable[[str], None] | None = None):
        self.show = show
        self.drone = drone
        self.clock = clock
        self.true_offset_s = getattr(clock, "utc_offset_s", 0.0)
        """This process's clock error (known to the emulation only, for the rehearsal report)."""
        # Control steps fall on a UTC grid, so every drone steps at the same instants (to its clock error).
        dt = 1.0 / config.control.control_hz
        self.fleet = Fleet(show, [drone], config, math.inf, math.inf, start_utc=math.ceil(clock.utc() / dt) * dt)
        self.fleet.clock_off[:] = 0.0          # this process's clock is the drone's clock
        self.fleet.link_ok[:] = False           # the GCS is heard only through the link (`_on_message`)
        self.fleet.gcs_heard[:] = self.fleet.t
        if self.fleet.avoidance is not None:
            # The others' compiled paths (every drone has the show), for when this drone is off its own.
            from .nmpc.fleet import show_paths

            self.fleet.avoidance.remote = show_paths(show, [k for k in range(1, show.n_drones + 1) if k != drone])
            self.fleet.avoidance.prepare()       # its NMPC built now, not when it must first give way
        self._plan_sent = -math.inf
        keys = load_drone(keys_file)
        where = show.networks.address(drone)
        if (keys.network, keys.drone) != (where.network, where.system_id):
            from link.keys import drone_key_name

            raise KeyFileError(f"{keys_file}: the key of network {keys.network} system id {keys.drone}, but drone "
                               f"{drone} of this show is system id {where.system_id} on network {where.network}; "
                               f"give it {drone_key_name(where.system_id, where.network)}")
        self.network, self.system_id = where.network, where.system_id
        """This drone's network and MAVLink system id there (`showfile.networks`)."""
        self._key_lock = lock_key(keys_file)
        self.endpoint = DroneEndpoint(keys, clock, ground, on_message=self._on_message, bind_host=bind_host)
        self.firmware, self.dirty = firmware_version()
        self.show_hash = list(bytes.fromhex(show.source_sha256)[:8])
        self.acks: list[tuple[int, int, int, str]] = []
        self.commands_accepted: list[dict] = []
        """Every command obeyed, once: {utc, command, session, seq}."""
        self.commands_refused: list[dict] = []
        """Every command refused, once: {utc, command, session, seq, reason}."""
        self._answered: dict[tuple, tuple[int, int, str]] = {}
        self._warn = warn or (lambda text: print(text, file=sys.stderr, flush=True))
        self._errors_seen = [0] * len(ground)
        # fsync once per second of wall time: durability is about real power cuts, whatever the clock's speed
        # (on a 4x clock, once per simulated second would be 64 blocking syncs a second for 16 drones).
        self.log = (FlightLog(Path(state_dir) / f"drone_{drone:03d}.log", time.monotonic) if state_dir else None)
        self._last_events = 0
        self.path_start_true: float | None = None
        """True UTC of the first control step flown on the path, s."""
        self.track: dict[float, list[float]] = {}
        """True UTC rounded to 0.1 s -> true position, for the flown separation."""
        self.max_lag_s = 0.0
        """Largest delay of the emulation behind the clock after catching up (0 when it keeps up)."""
        self.max_lag_at: float | None = None
        """Simulated UTC of that delay."""
        self.step_cpu_s = 0.0
        """Process CPU time spent in the stepping loop (steps, status, log), s."""
        self.steps = 0

    def drone_utc(self) -> float:
        """UTC as this drone believes it: its clock plus any injected clock fault, s."""
        return self.clock.utc() + float(self.fleet.clock_off[0])

    def _on_message(self, sender: int, msg, link: int) -> None:
        f = self.fleet
        if f.link_cut[0]:
            return                                          # link_loss: the radios hear nothing at all
        f.gcs_heard[:] = f.t
        kind = msg.get_type()
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, self.system_id):
            return                                          # addressed to another drone (system ids per network)
        if kind in ("NS_TAKEOFF", "NS_ORIGIN_SYNC", "NS_FLEET_COMMAND"):
            key = (self.endpoint.receiver.peer_run, msg.seq, kind, getattr(msg, "command", None))
            done = self._answered.get(key)
            if done is not None:                            # a retransmission: answer again, obey once
                self._send_ack(msg.seq, *done)
                return
        if kind == "NS_TAKEOFF":
            if abs(msg.height_cm / 100.0 - self.show.takeoff_altitude_m) > 0.5:
                why = f"h must be {self.show.takeoff_altitude_m:g} m"
            else:
                why = f.schedule(msg.t1_utc_ms / 1000.0, msg.t2_utc_ms / 1000.0)
            self._ack(msg.seq, d.NS_CMD_TAKEOFF, why)
        elif kind == "TIMESYNC" and msg.tc1 == 0:          # the ground's request: answer on receipt
            self.endpoint.send([d.MAVLink_timesync_message(int(self.drone_utc() * 1e9), msg.ts1)])
        elif kind == "NS_PLAN":                              # a neighbour's prediction, relayed by the ground
            av = f.avoidance
            # Its `drone` is a system id of this drone's network (the ground relays plans within a network).
            other = self.show.networks.drone_at(self.network, msg.drone)
            if av is not None and other is not None and other != self.drone:
                b = plan_broadcast(msg, av.params.horizon, av.params.dt_s, other)
                if b is not None:
                    av.receive(b)
        elif kind == "NS_ORIGIN_SYNC":
            why = f.origin_sync(msg.lat_e7 / 1e7, msg.lon_e7 / 1e7, msg.amsl_mm / 1000.0, msg.heading_cdeg / 100.0)
            self._ack(msg.seq, d.NS_CMD_ORIGIN_SYNC, why)
        elif kind == "NS_FLEET_COMMAND":
            cmd = msg.command
            mask = np.ones(1, dtype=bool)
            why = None
            if cmd == d.NS_CMD_PREFLIGHT_CHECK:
                why = None if f.preflight_ok.all() else "pre-flight checks have not passed yet"
            elif cmd == d.NS_CMD_ARM:
                why = ("pre-flight checks have not passed" if not f.preflight_ok.all()
                       else next((w for w in f.origin_error if w), None))
            elif cmd == d.NS_CMD_LAND:
                why = f.command_land(mask)
            elif cmd == d.NS_CMD_RETURN_HOME:
                f._precaution(mask, "return_home", "operator command")
            elif cmd == d.NS_CMD_HOLD:
                why = f.command_hold(mask)
            elif cmd == d.NS_CMD_TERMINATE:
                f._precaution(mask, "terminated", "operator command")
            elif cmd == d.NS_CMD_ABORT:
                why = None if (f.mode == 0).all() else "already flying"
                if why is None:
                    f.t1 = f.t2 = math.inf
            else:
                why = "unknown command"
            self._ack(msg.seq, cmd, why)

    def _send_plan(self) -> None:
        """Send this tick's prediction, if the avoidance made one (off its plan or giving way)."""
        av = self.fleet.avoidance
        for b in av.outbox:
            if b.t0_utc > self._plan_sent:
                self._plan_sent = b.t0_utc
                self.endpoint.send([plan_message(b, av.params.dt_s, self.system_id)])

    def _ack(self, seq: int, command: int, why: str | None) -> None:
        result = d.NS_RESULT_ACCEPTED if why is None else d.NS_RESULT_REJECTED
        session = self.endpoint.receiver.session_id
        kind = {d.NS_CMD_TAKEOFF: "NS_TAKEOFF", d.NS_CMD_ORIGIN_SYNC: "NS_ORIGIN_SYNC"}.get(command, "NS_FLEET_COMMAND")
        key = (self.endpoint.receiver.peer_run, seq, kind, None if kind != "NS_FLEET_COMMAND" else command)
        self._answered[key] = (command, result, why or "")
        if len(self._answered) > ANSWERED:
            del self._answered[next(iter(self._answered))]
        entry = {"utc": round(self.clock.utc(), 3), "command": COMMAND_NAMES.get(command, str(command)),
                 "session": session, "seq": seq}
        if why is None:
            self.commands_accepted.append(entry)
        else:
            entry["reason"] = why
            self.commands_refused.append(entry)
        if self.log is not None:
            self.log.write({**entry, "result": "accepted" if why is None else "refused"})
        self.acks.append((seq, command, result, why or ""))
        self._send_ack(seq, command, result, why or "")

    def _send_ack(self, seq: int, command: int, result: int, why: str) -> None:
        self.endpoint.send([d.MAVLink_ns_command_ack_message(seq, command, result, why.encode()[:24])])

    def _check_send_errors(self) -> None:
        """Socket errors are reported, not swallowed: the flight log and stderr get each link's new ones."""
        for i, st in enumerate(self.endpoint.send_report()):
            if st["errors"] > self._errors_seen[i]:
                new = st["errors"] - self._errors_seen[i]
                self._errors_seen[i] = st["errors"]
                text = (f"drone {self.drone}: link {i + 1}: {new} send error(s) ({st['errors']} in all), "
                        f"last: {st['last_error']}")
                if self.log is not None:
                    self.log.write({"utc": round(self.fleet.t, 3), "event": text})
                self._warn(text)

    def status(self):
        """The NS_FLEET_STATUS message for now."""
        f = self.fleet
        p = f.kf_x[0, 0:3]
        sats, fix = (18, d.GPS_FIX_TYPE_RTK_FIXED) if f.rtk_ok[0] else ((9, d.GPS_FIX_TYPE_3D_FIX) if f.backup_ok[0]
                                                                         else (0, d.GPS_FIX_TYPE_NO_FIX))
        return d.MAVLink_ns_fleet_status_message(
            int(f.t * 1000), int(p[0] * 1000), int(p[1] * 1000), int(p[2] * 1000),
            int(f.clock_off[0] * 1e6), self.firmware, int(f.status_flags()[0]), 0,
            int(min(f.voltage[0], 65.0) * 1000), int(min(f.track_err[0], 65.0) * 1000),
            _MODE_CODE[MODES[f.mode[0]]], sats, fix, int(self.dirty), self.show_hash,
            *(max(-32767, min(32767, round(v * 100))) for v in f.kf_x[0, 3:6].tolist()))

    async def run(self, stop: asyncio.Event, status_hz: float = 10.0) -> None:
        """Step the emulation to the clock, send status, until `stop` is set."""
        await self.endpoint.start()
        f = self.fleet
        next_status = next_beat = f.t
        beat = d.MAVLink_heartbeat_message(d.MAV_TYPE_QUADROTOR, d.MAV_AUTOPILOT_GENERIC, 0, 0, d.MAV_STATE_ACTIVE, 3)
        speed = getattr(self.clock, "speed", 1.0)
        # Real time: wake when each control step is due. A fast clock: wake every WAKE_S of wall time,
        # the fleet's drones at phases spread over that period (golden-ratio steps by drone number), so
        # they do not all become runnable at the same instant.
        bursts = f.dt_ctrl / speed < WAKE_S
        phase = (self.drone * 0.6180339887) % 1.0 * WAKE_S
        try:
            while not stop.is_set():
                now = self.clock.utc()
                steps = 0
                # Catch up in slices so one late drone cannot starve the others on a shared loop.
                cpu0 = time.process_time()
                while f.t + f.dt_ctrl <= now and steps < CATCH_UP_STEPS:
                    f.step()
                    steps += 1
                    if f.avoidance is not None:
                        self._send_plan()
                    true_t = f.t - self.true_offset_s
                    if self.path_start_true is None and f.mode[0] == 4:      # path
                        self.path_start_true = true_t
                    key = round(true_t, 1)
                    if abs(true_t - key) < f.dt_ctrl / 2 and f.x[0, 2] > 0.5:
                        self.track[key] = [round(float(v), 4) for v in f.x[0, 0:3]]
                    if f.t >= next_status:
                        next_status = f.t + 1.0 / status_hz
                        messages = [self.status()]
                        if f.t >= next_beat:                                 # MAVLink's 1 Hz heartbeat
                            next_beat = f.t + 1.0
                            messages.append(beat)
                        self.endpoint.send(messages)
                        self._check_send_errors()
                        if self.log is not None:                             # the log at the status rate
                            self._write_log()
                if steps:
                    self.step_cpu_s += time.process_time() - cpu0
                    self.steps += steps
                now = self.clock.utc()
                if f.mode[0] != 0:                                           # airborne or done
                    if now - f.t - f.dt_ctrl > self.max_lag_s:
                        self.max_lag_s, self.max_lag_at = now - f.t - f.dt_ctrl, f.t
                if steps == CATCH_UP_STEPS:
                    await asyncio.sleep(0)                                   # behind: carry on after messages
                    continue
                if bursts:
                    wall = time.monotonic()
                    await asyncio.sleep((math.floor((wall - phase) / WAKE_S) + 1) * WAKE_S + phase - wall)
                else:
                    await asyncio.sleep((f.t + f.dt_ctrl - now) / speed + 1e-4)
        finally:
            self.endpoint.close()
            self._key_lock.release()
            if self.log is not None:
                self._write_log()
                self.log.close()

    def report(self) -> dict:
        """This drone's part of a rehearsal report (the batch report's fields plus timing and link counts)."""
        f = self.fleet
        n = f.err_n[0]
        pad = float(np.hypot(*(f.x[0, 0:2] - f.pads[0, 0:2])))
        final = f.final_state()[0]
        return {
            "rms_error_m": float(math.sqrt(f.err_sq[0] / n)) if n else None,
            "max_error_m": float(f.err_max[0]) if n else None,
            "max_velocity_error_mps": float(f.verr_max[0]) if n else None,
            "events": f.events[0], "final_state": final,
            "landed_on_pad": bool(final == "landed" and pad < 0.5 and f.x[0, 2] < 0.05),
            "path_start_true_utc": self.path_start_true,
            "clock_offset_ms": (self.true_offset_s + float(f.clock_off[0])) * 1000,
            "sent": list(self.endpoint.sent), "track": self.track,
            "send": self.endpoint.send_report(), "unsent": self.endpoint.unsent,
            "received": [{"packets": st.packets, "duplicates": st.duplicates, "lost": st.lost,
                          "handshakes": st.handshakes, "rejected": dict(st.rejected)}
                         for st in self.endpoint.receiver.stats],
            "sessions": list(self.endpoint.sessions.established),
            "commands_accepted": list(self.commands_accepted), "commands_refused": list(self.commands_refused),
            "cpu_s": round(time.process_time(), 3), "steps": self.steps,
            "step_cpu_ms": round(1000 * self.step_cpu_s / self.steps, 4) if self.steps else None,
            "control_hz": f.cfg.control.control_hz,
            "max_lag_ms": round(max(self.max_lag_s, 0.0) * 1000, 1), "max_lag_at_utc": self.max_lag_at,
            **({} if f.avoidance is None else {"avoidance": f.avoidance.report()}),
        }

    def _write_log(self) -> None:
        f = self.fleet
        events = f.events[0]
        for e in events[self._last_events:]:
            self.log.write({"utc": round(f.t, 3), "event": e})
        self._last_events = len(events)
        p = f.x[0, 0:3]
        self.log.write({"utc": round(f.t, 3), "mode": MODES[f.mode[0]], "p": [round(float(v), 3) for v in p],
                        "battery_v": round(float(f.voltage[0]), 2)})


async def run_live(show: Show, drone: int, keys_file: str, ground: list[tuple[str, int]], config: FleetConfig,
                   *, speed: float = 1.0, state_dir: str | None = None, stop: asyncio.Event | None = None,
                   anchor: tuple[float, float] | None = None, clock_offset_ms: float = 0.0,
                   report_file: str | None = None, bind_host: str | None = None,
                   parent_pid: int | None = None) -> None:
    """Run one live drone until interrupted (or `stop` is set, or `parent_pid` dies).

    Args:
        show: compiled show.
        drone: drone number.
        keys_file: its key file.
        ground: GCS (host, port) per link.
        config: emulation configuration.
        speed: simulated seconds per wall second (1: real time).
        state_dir: flight log directory.
        stop: set to end the loop (SIGTERM and SIGINT set it too).
        anchor: (wall s, simulated UTC s) shared by every process of a rehearsal.
        clock_offset_ms: this drone's clock error.
        report_file: where to write `LiveDrone.report()` on exit (durably, mode 0600).
        bind_host: the drone's local address (None: all interfaces).
        parent_pid: the process that started this one (a rehearsal): its death, even by SIGKILL, stops
            the drone (`onboard.parent`: the kernel's parent-death signal, and a watch of the parent pid).
    """
    import json
    import signal

    from .parent import parent_gone, set_parent_death_signal, watch_parent

    if parent_pid is not None:
        set_parent_death_signal(signal.SIGTERM)

    now = time.time()
    wall, utc = anchor or (now, now)
    clock: Clock = (SystemClock(clock_offset_ms / 1000.0) if speed == 1.0 and anchor is None
                    else ScaledClock(speed, wall, utc, clock_offset_ms / 1000.0))
    live = LiveDrone(show, drone, keys_file, ground, config, clock, state_dir, bind_host=bind_host)
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError):
            pass
    watch = None
    if parent_pid is not None:
        if parent_gone(parent_pid):                  # it died before the death signal was asked for
            stop.set()
        watch = asyncio.create_task(watch_parent(parent_pid, stop))
    try:
        await live.run(stop)
    finally:
        if watch is not None:
            watch.cancel()
    if report_file:
        from link.files import write_private_atomic

        write_private_atomic(Path(report_file), json.dumps(live.report()).encode())
