"""`nightshow rehearse`: the whole fleet on one machine, real processes, the real encrypted link (paper 6.3).

Steps: compile the source if given one (`nightshow compile`, a subprocess:
the ground station never imports the compiler), provision keys into a temp
directory, start one `nightshow emulate --live` process per drone (each with
its own clock error and both links), start the ground station (the dashboard
unless headless), send origin sync and takeoff(h, t1, 1, t2), wait until every
drone has stopped its motors, stop every process and report.

Every process shares one clock anchor (`ScaledClock`), so `--speed K` runs
one simulated UTC K times faster for all.

Ctrl-C (SIGINT) lands every drone it can: drones still on the ground get an
abort (their scheduled take-off is cancelled), flying ones a land command
(descend where they are); the rehearsal waits for every motor to stop, then
stops the processes and writes the report (exit 130). A second Ctrl-C stops
at once; SIGTERM and SIGHUP stop without landing. The drone processes run in
their own sessions, so a terminal's Ctrl-C reaches only the rehearsal.
"""

from __future__ import annotations

import asyncio
import json
from collections import Counter
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from choreography.showfile import read_show, write_atomic
from link import _dialect as d
from link.air import LINK_FAULT_KINDS, Air, LinkFault, LinkFaultError, check_radios, link_fault
from link.clock import ScaledClock
from link.errors import LinkError
from link.keys import init_master, load_master, provision_drone
from onboard.flown import FlownSeparation, separation_failure

from .app import GroundStation
from .fleet import COLOURS


MAX_LAG_MS = 1000.0
"""Largest delay (simulated ms) of any drone behind the shared clock for a run to count as synchronous.

Seconds of lag mean the host could not run the fleet at this speed (16 drone processes at 4x on two
cores lag by minutes); a few hundred ms are the host stalling now and then (a browser rendering the
dashboard in software on the same cores), reported as a warning."""
WARN_LAG_MS = 250.0
LAND_TIMEOUT_S = 300.0
"""Simulated seconds a Ctrl-C landing may take (descent from the highest formation at the landing speed)."""
RADIOS = 2
"""Radio links per drone (the paper's pair)."""


class RehearsalError(LinkError, ValueError):
    """The rehearsal could not be set up or run (message says why)."""


@dataclass(frozen=True)
class RehearsalConfig:
    """How to rehearse."""

    speed: float = 1.0
    start_in_s: float = 30.0
    """Simulated seconds from the moment every drone is up and has passed its pre-flight checks to t1."""
    start_utc: float | None = None
    """Absolute UTC of t1 (`--start-at`; the shared clock equals UTC at launch), instead of `start_in_s`."""
    hold_s: float = 2.0
    """Hover between the end of the take-off and t2."""
    headless: bool = False
    http_port: int = 8080
    faults: tuple[str, ...] = ()
    """`DRONE:NAME@T` specs, passed to that drone's process."""
    link_faults: tuple[LinkFault, ...] = ()
    """Faults of the air between the ground station and the drones (a relay is inserted when any)."""
    wind_mps: float = 0.0
    """Constant wind speed; one direction (drawn from the seed) for the whole fleet: one air mass."""
    clock_error_ms: float = 1.0
    """Standard deviation of each drone's UTC error."""
    seed: int = 0
    avoid: str = "none"
    """Online avoidance of every drone process (`emulate --live --avoid`): "none" or "nmpc"."""
    timeout_s: float = 3600.0
    """Simulated seconds after t1 before giving up."""
    max_lag_ms: float = MAX_LAG_MS
    """Largest lag of a drone behind the shared clock for the run to count as synchronous, simulated ms."""


def load_faults(path: str | Path) -> tuple[tuple[str, ...], tuple[LinkFault, ...]]:
    """Read a faults file: `[[drone]]` tables (drone, fault, at, optional value) and `[[link]]` tables.

    A `[[link]]` table has `kind` (radio_down, loss, burst, forge), optional `radio`, `from` and `until`
    (show time, s) and the kind's parameters (`percent`, `mean_ms`, `rate_hz`)::

        [[drone]]
        drone = 7
        fault = "gps_loss"
        at = 95

        [[link]]
        kind = "radio_down"
        radio = 2
        from = 60
        until = 120

    Returns:
        (drone fault specs as for `--fault`, link faults).

    Raises:
        RehearsalError: naming the file, the entry and what to change.
    """
    import tomllib

    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise RehearsalError(f"{path}: cannot read the faults file ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise RehearsalError(f"{path}: not valid TOML: {exc}") from None
    unknown = set(data) - {"drone", "link"}
    if unknown:
        raise RehearsalError(f"{path}: unknown section(s) {', '.join(sorted(unknown))}; expected [[drone]] and [[link]]")
    specs = []
    for i, e in enumerate(_tables(path, data, "drone"), 1):
        where = f"{path}: [[drone]] #{i}"
        extra = set(e) - {"drone", "fault", "at", "value"}
        if extra or not {"drone", "fault", "at"} <= set(e):
            raise RehearsalError(f"{where}: needs drone, fault and at (and optionally value), "
                                 f"got {', '.join(sorted(e)) or 'nothing'}")
        value = e.get("value")
        text = f"{e['drone']}:{e['fault']}" + ("" if value is None else f"={json.dumps(value)}") + f"@{e['at']}"
        specs.append(check_fault(text, where))
    links = []
    for i, e in enumerate(_tables(path, data, "link"), 1):
        where = f"{path}: [[link]] #{i}"
        e = dict(e)
        kind = e.pop("kind", None)
        if kind not in LINK_FAULT_KINDS:
            raise RehearsalError(f"{where}: kind must be one of {', '.join(LINK_FAULT_KINDS)}, got {kind!r}")
        try:
            window = {"start_s": float(e.pop("from", -math.inf)), "end_s": float(e.pop("until", math.inf))}
            radio = e.pop("radio", None)
            params = {k: float(v) for k, v in e.items()}
        except (TypeError, ValueError):
            raise RehearsalError(f"{where}: from, until and the parameters must be numbers") from None
        try:
            links.append(link_fault(kind, where, radio=radio, **window, **params))
        except LinkFaultError as exc:
            raise RehearsalError(str(exc)) from None
    return tuple(specs), tuple(links)


def _tables(path: Path, data: dict, name: str) -> list[dict]:
    tables = data.get(name, [])
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise RehearsalError(f"{path}: {name} must be an array of tables, [[{name}]]")
    return tables


def check_fault(text: str, where: str) -> str:
    """Check a drone fault spec and return it.

    Args:
        text: `DRONE:NAME[=VALUE]@T`, as for `--fault`.
        where: the flag or file entry, for the error.

    Raises:
        RehearsalError: naming `where` and what is wrong.
    """
    from onboard.errors import FaultSpecError
    from onboard.faults import parse_fault

    try:
        parse_fault(text)
    except FaultSpecError as exc:
        raise RehearsalError(f"{where}: {str(exc).split(': ', 1)[-1]}") from None
    return text


def rehearse(source: str, config: RehearsalConfig, report_path: str | None = None) -> tuple[int, dict]:
    """Run a rehearsal; returns (exit status, report).

    Args:
        source: a show source (.toml) or a compiled show (.nshow).
        config: how.
        report_path: where to write the JSON report.
    """
    check_radios(config.link_faults, RADIOS)          # before anything starts
    with tempfile.TemporaryDirectory(prefix="nightshow-rehearsal-") as tmp:
        tmpd = Path(tmp)
        nshow = Path(source)
        if nshow.suffix == ".toml":
            out = tmpd / "show.nshow"
            res = subprocess.run([sys.executable, "-m", "choreography.cli", "compile", source, "-o", str(out)],
                                 capture_output=True, text=True)
            if res.returncode != 0:
                raise RehearsalError(res.stderr.strip().removeprefix("nightshow: error: "))
            nshow = out
        show = read_show(nshow)
        return asyncio.run(_run(show, nshow, tmpd, config, report_path))



def _tiles(gs: GroundStation) -> dict[str, list]:
    """Each drone's dashboard tile now: {"3": [colour, [reason, ...]]}, a measured clock offset in numbers."""
    gs.take_statuses()                          # the statuses heard since the station's last update as well
    snap = gs.monitor.update(gs.endpoint.receiver.stats)
    out = {}
    for k, n in enumerate(snap.drone.tolist()):
        health = snap.health[k]
        reasons = []
        for r in health.reasons:
            text = r.text
            if r.kind == "clock":
                off = gs.registry.drones[n].clock_offset()
                if off:
                    text = f"clock {off[0] * 1000:+.1f} ms off (measured to +/-{off[1] * 500:.1f} ms)"
            reasons.append(text)
        out[str(n)] = [COLOURS[health.colour], reasons]
    return out


async def _run(show, nshow: Path, tmp: Path, cfg: RehearsalConfig, report_path: str | None) -> tuple[int, dict]:
    keys_dir = tmp / "keys"
    init_master(keys_dir)
    master = load_master(keys_dir)
    n = show.n_drones
    # One key per (network, system id): a fleet over 254 drones flies on several networks (showfile.networks).
    where = [show.networks.address(k) for k in range(1, n + 1)]
    keys = [provision_drone(keys_dir, a.system_id, a.network) for a in where]
    now = time.time()
    clock = ScaledClock(cfg.speed, now, now)
    signals = _Signals(asyncio.get_running_loop())
    gs = GroundStation(show, master, clock, [("127.0.0.1", 0)] * RADIOS, http_port=cfg.http_port,
                       log_path=tmp / "events.log", gui=not cfg.headless)
    await gs.start()
    if gs.url is not None:
        print(f"dashboard on {gs.url}", flush=True)
    schedule: dict[str, float] = {}
    report_extra: dict = {}
    airs: list[Air] = []
    radio_addrs = gs.network_addrs                      # per network, the ground's address per radio
    if cfg.link_faults:
        # The air of each network's radios, with the same faults (radio N is radio N of every network).
        radio_addrs = []
        for k, addrs in enumerate(gs.network_addrs):
            airs.append(Air(addrs, cfg.link_faults, speed=cfg.speed, seed=cfg.seed + 1000 * k, sim_now=clock.now,
                            show_time=lambda: (float(show.segments.show_time(clock.utc(), schedule["t1"],
                                                                             schedule["t2"])) if schedule else None)))
            radio_addrs.append(await airs[-1].start())
    air = airs[0] if airs else None
    rng = np.random.default_rng(cfg.seed)
    offsets = rng.normal(0.0, cfg.clock_error_ms, n)
    heading = rng.uniform(0.0, 2 * math.pi)
    wind = (cfg.wind_mps * math.cos(heading), cfg.wind_mps * math.sin(heading), 0.0)
    report_extra["wind_mps"] = [round(w, 3) for w in wind]
    gcs = [",".join(f"{h}:{p}" for h, p in addrs) for addrs in radio_addrs]
    procs = []
    for k in range(1, n + 1):
        argv = [sys.executable, "-m", "choreography.cli", "emulate", str(nshow), "--live", "--drone", str(k),
                "--keys", str(keys[k - 1]), "--gcs", gcs[where[k - 1].network - 1], "--bind", "127.0.0.1",
                "--speed", str(cfg.speed),
                "--anchor", f"{now}:{now}",
                "--clock-offset-ms", f"{offsets[k - 1]:.4f}", "--state-dir", str(tmp / f"d{k}"),
                "--report-file", str(tmp / f"d{k}.json"), "--seed", str(cfg.seed + k),
                "--wind=" + ",".join(f"{w:.6f}" for w in wind), "--avoid", cfg.avoid]   # "=": a value may start with "-"
        for f in cfg.faults:
            if f.split(":", 1)[0] == str(k):
                argv += ["--fault", f]
        procs.append(start_drone(argv))
    stop = asyncio.Event()
    gs_task = asyncio.create_task(gs.run(stop))
    status = 0
    try:
        # A drone process that dies is reported at once (below); this bound only ends a hung start-up, so
        # it allows for a loaded machine starting n Python processes at once (one 16-drone run beside the
        # test suite and a compile took over 120 s).
        await _wait(signals, lambda: len(gs.registry.drones) == n, 300.0 * max(1.0, n / 16), "every drone heard",
                    procs, missing=lambda: "none from drone(s) " + ", ".join(
                        str(k) for k in range(1, n + 1) if k not in gs.registry.drones))
        await _wait(signals, lambda: all(v.flags & d.NS_LL_PREFLIGHT_OK for v in gs.registry.drones.values()),
                    60.0, "the pre-flight checks", procs)
        gs.send_origin_sync()
        origin = max(gs.registry.commands)
        # The lead to t1 counts from the origin's acknowledgements, not from the command's sending: a loaded
        # host that takes seconds to answer does not eat into it (the takeoff's round trip is the same).
        await _acknowledged(signals, gs, n, origin, "origin sync", 60.0 * max(1.0, n / 16), procs)
        if cfg.start_utc is None:
            t1 = math.ceil((clock.utc() + cfg.start_in_s) / 0.02) * 0.02
        else:
            t1 = math.ceil(cfg.start_utc / 0.02) * 0.02
            if t1 - clock.utc() < 2.0 * cfg.speed:
                raise RehearsalError(f"the fleet was ready only {t1 - clock.utc():.1f} s (simulated) before the "
                                     "--start-at time: choose a later one")
        t2 = t1 + show.segments.takeoff_end_s + cfg.hold_s
        schedule.update(t1=t1, t2=t2)
        gs.send_takeoff(t1, t2)
        print(f"rehearsal: {n} drones, take-off at simulated UTC {t1:.3f}, path at {t2:.3f} "
              f"(speed {cfg.speed:g}x)", flush=True)
        take = max(gs.registry.commands)
        await _acknowledged(signals, gs, n, take, "takeoff", 30.0, procs, also=(origin,))
        await _wait(signals, lambda: clock.utc() > t1 + 1.0, (t1 - clock.utc() + 5) / cfg.speed + 10, "take-off",
                    procs)
        # Done when every drone, on its own clock past the take-off, reports its motors stopped (a drone
        # whose process lags behind the shared clock, or whose last status is stale, is waited for).
        flying: list[float] = []

        def _announce() -> None:
            # Once, on stderr (progress, not the run's result): every drone reports flying the show. What
            # waits on the fleet being in the air (a test's Ctrl-C) waits for this line, not for a time.
            if not flying and all(v.status.mode == d.NS_MODE_PATH for v in gs.registry.drones.values()):
                flying.append(clock.utc())
                print(f"rehearsal: every drone is flying the show (simulated UTC {flying[0]:.3f})",
                      file=sys.stderr, flush=True)

        await _wait(signals, lambda: all(v.status.utc_ms / 1000.0 > t1 + 1.0 and not v.flags & d.NS_LL_ARMED
                                         for v in gs.registry.drones.values()),
                    cfg.timeout_s / cfg.speed, "every drone to stop its motors", procs, repeat=_announce,
                    every_s=0.1)
    except _Interrupted as why:
        status = 130
        report_extra["interrupted"] = why.args[0]
        if why.args[0] == "SIGINT" and gs.registry.drones:
            await _land_all(gs, clock, cfg, procs, signals)
    finally:
        signals.close()
        # Each drone's dashboard tile as the run ended (before its process stops and the tile goes grey).
        report_extra["tiles"] = _tiles(gs)
        for p in procs:
            if p.poll() is None:
                p.terminate()
        _reap(procs)
        stop.set()
        await gs_task
        for a in airs:
            a.close()
    report = _report(show, tmp, gs)
    report["t1_utc"], report["t2_utc"] = schedule.get("t1"), schedule.get("t2")
    report.update(report_extra)
    # Show time of the worst lag (when the host stalls, every drone's worst falls at about the same time).
    worst = max(report["drones"].values(), key=lambda v: v.get("max_lag_ms") or 0.0)
    report["max_lag_at_s"] = (float(show.segments.show_time(worst["max_lag_at_utc"], schedule["t1"], schedule["t2"]))
                              if schedule and worst.get("max_lag_at_utc") is not None else None)
    if report["step_cpu_ms"]:
        # Cores the drone processes' stepping took on average: the machine's load from the emulation.
        hz = next(v["control_hz"] for v in report["drones"].values() if v.get("control_hz"))
        report["drone_cores"] = round(report["step_cpu_ms"] / 1000 * hz * cfg.speed * len(report["drones"]), 3)
    if air is not None:
        report["air"] = [st.as_dict() for st in air.stats]
        if len(airs) > 1:
            report["air_by_network"] = [[st.as_dict() for st in a.stats] for a in airs]
    # A drone process that cannot keep up with the shared clock still tracks its own reference, but the
    # fleet is no longer synchronous in real time: the run did not rehearse the show.
    report["kept_up"] = (report["max_lag_ms"] or 0.0) <= cfg.max_lag_ms
    report["drone_pids"] = [p.pid for p in procs]
    report["networks"] = list(show.networks.spec())
    failures = [f"interrupted ({report['interrupted']})"] if "interrupted" in report else []
    for k, v in report["drones"].items():
        why = [f"ended in {v['final_state']}"] if v["final_state"] != "landed" else []
        if "interrupted" not in report:          # else landing where it was is what was asked for
            if not any(e["cause"] == "show complete" for e in v["events"]):
                why.append("did not complete the show")
            if v["final_state"] == "landed" and not v["landed_on_pad"]:
                why.append("landed off its pad")
        if why:
            failures.append(f"drone {k} {' and '.join(why)}")
    if not report["kept_up"]:
        failures.append(f"the emulation fell {report['max_lag_ms'] / 1000:.1f} s (simulated) behind the shared clock")
    if report["min_separation_flown_m"] is not None and schedule:
        t_show = float(show.segments.show_time(report["min_separation_flown_true_utc"], schedule["t1"], schedule["t2"]))
        report["min_separation_t"] = round(t_show, 2)
        unsafe = separation_failure(show.min_separation_m, report["min_separation_flown_m"],
                                    tuple(report["min_separation_pair"]), t_show)
        if unsafe:
            failures.append(unsafe)
    report["failures"] = failures
    if report_path:
        write_atomic(Path(report_path), (json.dumps(report, indent=1) + "\n").encode())
    return (status or (1 if failures else 0)), report


def start_drone(argv: list[str]) -> subprocess.Popen:
    """Start one drone process (`argv`: its `emulate --live` command line).

    In its own session, so the terminal's Ctrl-C reaches only this process, which lands the fleet; told
    to exit with this process (`--parent-pid`), so no drone outlives a rehearsal killed by SIGKILL.
    """
    return subprocess.Popen([*argv, "--parent-pid", str(os.getpid())], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, start_new_session=True)


def _reap(procs: list[subprocess.Popen], grace_s: float = 20.0) -> None:
    """Wait for every drone process to exit (SIGKILL after `grace_s` of wall time), so none outlives the run."""
    end = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        if p.stderr is not None:
            p.stderr.close()


class _Interrupted(Exception):
    """A signal arrived (its name is the argument)."""


class _Signals:
    """SIGINT (Ctrl-C), SIGTERM and SIGHUP noted on the loop while a rehearsal runs."""

    def __init__(self, loop: asyncio.AbstractEventLoop):
        self.loop = loop
        self.pending: str | None = None
        self._installed = []
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            try:
                loop.add_signal_handler(sig, self._note, sig.name)
                self._installed.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):     # not the main thread (tests)
                pass

    def _note(self, name: str) -> None:
        self.pending = name

    def take(self) -> str | None:
        name, self.pending = self.pending, None
        return name

    def close(self) -> None:
        for sig in self._installed:
            self.loop.remove_signal_handler(sig)
        self._installed = []


async def _land_all(gs: GroundStation, clock, cfg: RehearsalConfig, procs, signals: _Signals) -> None:
    """Ctrl-C: keep the grounded drones down, land the flying ones where they are, wait for their motors."""
    since = clock.utc()
    print("rehearsal: interrupted: landing every drone (Ctrl-C again to stop at once)", flush=True)
    gs.send_command(d.NS_CMD_ABORT)                 # a scheduled take-off is cancelled (refused once airborne)
    gs.send_command(d.NS_CMD_LAND)                  # descend on the spot (refused on the ground)
    try:
        await _wait(signals, lambda: all(v.status.utc_ms / 1000.0 > since + 0.5 and not v.flags & d.NS_LL_ARMED
                                         for v in gs.registry.drones.values()),
                    LAND_TIMEOUT_S / cfg.speed + 10, "every drone to land", procs)
    except (_Interrupted, RehearsalError) as exc:
        print(f"rehearsal: stopping without waiting for the landing ({exc})", flush=True)


async def _acknowledged(signals: _Signals, gs: GroundStation, n: int, seq: int, what: str, wall_timeout: float,
                       procs, also: tuple[int, ...] = ()) -> None:
    """Wait for drones 1..n to answer command `seq`; any refusal is a RehearsalError naming drones and reasons.

    A command or its answer lost on both radios is sent again (same sequence number: obeyed once), and so
    are the earlier commands `also` while some drone has not answered them.
    """
    acks = lambda: gs.registry.commands[seq].acks                           # noqa: E731
    await _wait(signals, lambda: len(acks()) == n, wall_timeout, f"{what} acknowledgements", procs,
                missing=lambda: "none from drone(s) " + ", ".join(str(k) for k in range(1, n + 1) if k not in acks()),
                repeat=lambda: [gs.repeat_unanswered(s) for s in (*also, seq)])
    refused = {k: why for k, (r, why) in acks().items() if r != "accepted"}
    if refused:
        raise RehearsalError(f"{what} refused by drone(s) {', '.join(f'{k} ({w})' for k, w in refused.items())}")


async def _wait(signals: _Signals, cond, wall_timeout: float, what: str, procs, missing=None, repeat=None,
                every_s: float = 0.5) -> None:
    """Wait until `cond()`; `missing()` says what is still missing on a timeout; `repeat()` runs every `every_s`."""
    end = time.monotonic() + wall_timeout
    again = time.monotonic() + every_s
    while not cond():
        if repeat is not None and time.monotonic() >= again:
            repeat()
            again = time.monotonic() + every_s
        if (name := signals.take()) is not None:
            raise _Interrupted(name)
        dead = [k + 1 for k, p in enumerate(procs) if p.poll() is not None]
        if dead:
            err = procs[dead[0] - 1].stderr.read().decode(errors="replace").strip().splitlines()
            raise RehearsalError(f"drone {dead[0]}'s process exited ({err[-1] if err else 'no message'}) "
                                 f"while waiting for {what}")
        if time.monotonic() > end:
            raise RehearsalError(f"timed out waiting for {what}" + (f" ({missing()})" if missing is not None else ""))
        await asyncio.sleep(0.05)


def _report(show, tmp: Path, gs: GroundStation) -> dict:
    drones = {}
    for k in range(1, show.n_drones + 1):
        f = tmp / f"d{k}.json"
        drones[str(k)] = json.loads(f.read_text()) if f.exists() else {
            "rms_error_m": None, "max_error_m": None, "events": [], "final_state": "unknown", "landed_on_pad": False,
            "path_start_true_utc": None, "sent": [0, 0], "received": [], "track": {}}
    starts = [v["path_start_true_utc"] for v in drones.values() if v["path_start_true_utc"] is not None]
    # Flown separation: every drone's true position on a common 0.1 s grid of true time.
    grid: dict[str, list] = {}
    for k, v in drones.items():
        for t, p in v.get("track", {}).items():
            grid.setdefault(t, []).append((int(k), p))
    flown = FlownSeparation()                                   # timed in true UTC here, show time below
    for t, pts in grid.items():
        if len(pts) >= 2:
            flown.update(np.array([p for _, p in pts]), np.array([k for k, _ in pts]), float(t),
                         np.ones(len(pts), bool))          # a drone's track holds only its airborne samples
    links = []
    for i, st in enumerate(gs.endpoint.receiver.stats):
        # Drone -> ground as the ground station counted it, and ground -> drone as the drones counted it.
        down = [v["received"][i] for v in drones.values() if len(v.get("received", [])) > i]
        rejected_down = dict(sum((Counter(r["rejected"]) for r in down), Counter()))
        links.append({"sent": int(sum(v["sent"][i] for v in drones.values() if len(v.get("sent", [])) > i)),
                      "received": st.packets + st.duplicates, "lost": st.lost, "duplicates": st.duplicates,
                      "rejected": dict(st.rejected),
                      "downlink": {"sent": gs.endpoint.sent[i],
                                   "received": sum(r["packets"] + r["duplicates"] for r in down),
                                   "lost": sum(r["lost"] for r in down),
                                   "duplicates": sum(r["duplicates"] for r in down), "rejected": rejected_down}})
    for k, v in drones.items():
        v.pop("track", None)
        view = gs.registry.drones.get(int(k))
        off = view.clock_offset() if view is not None else None
        v["clock_offset_measured_ms"] = round(off[0] * 1000, 3) if off else None
        v["clock_sync_rtt_ms"] = round(off[1] * 1000, 3) if off else None
    errs = [abs(v["clock_offset_measured_ms"] - v["clock_offset_ms"]) for v in drones.values()
            if v.get("clock_offset_measured_ms") is not None and v.get("clock_offset_ms") is not None]
    return {
        "show": show.name,
        # the largest gap between a drone's clock error and the ground's time-sync measurement of it
        "clock_offset_error_ms": round(max(errs), 3) if errs else None,
        "start_spread_ms": (max(starts) - min(starts)) * 1000 if len(starts) >= 2 else None,
        "max_lag_ms": max((v.get("max_lag_ms", 0.0) for v in drones.values()), default=None),
        "step_cpu_ms": (round(float(np.mean(cpu)), 4)
                        if (cpu := [v["step_cpu_ms"] for v in drones.values() if v.get("step_cpu_ms")]) else None),
        **flown.report(),
        "min_separation_flown_true_utc": flown.t_s if math.isfinite(flown.distance_m) else None,
        "min_separation_required_m": show.min_separation_m,
        "min_separation_planned_m": show.validation.closest[0].distance_m if show.validation.closest else None,
        "link": links,
        "drones": drones,
    }
