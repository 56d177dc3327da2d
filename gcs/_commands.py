"""The `nightshow gcs` and `nightshow preview` subcommands. Only argparse at module level."""

from __future__ import annotations

import argparse
import sys

from link.errors import LinkError

USER_ERRORS = (LinkError,)
"""Errors the CLI prints as one line with exit status 2."""

_WARNING = ("warning: the dashboard has no login: anyone who can reach {host}:{port} can command the fleet")


def register(sub: argparse._SubParsersAction) -> None:
    """Add `gcs` and `preview`."""
    p = sub.add_parser("gcs", help="the ground station dashboard for a live fleet")
    p.add_argument("--show", required=True, help="compiled .nshow the fleet flies")
    p.add_argument("--keys", required=True, help="key directory with master.key")
    p.add_argument("--port", type=int, default=8080, help="dashboard port (default 8080)")
    p.add_argument("--host", default="127.0.0.1", help="dashboard address (default loopback; see the warning)")
    p.add_argument("--link", action="append", default=[], metavar="HOST:PORT",
                   help="a radio link to listen on (repeat for the second link; default 127.0.0.1:14550)")
    p.add_argument("--log", default="gcs-events.log", help="event log file")
    p.set_defaults(handler=cmd_gcs)
    p = sub.add_parser("rehearse", help="fly the whole fleet on this machine: one process per drone, the real link")
    p.add_argument("source", help="show source (.toml, compiled first) or compiled .nshow")
    when = p.add_mutually_exclusive_group()
    when.add_argument("--start-in", default="30s",
                      help="take-off this long (simulated) after every drone is up and checked (default 30s)")
    when.add_argument("--start-at", help="UTC time of take-off, HH:MM or HH:MM:SS (the next within 12 h)")
    p.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (default 1)")
    p.add_argument("--headless", action="store_true", help="no dashboard")
    p.add_argument("--port", type=int, default=8080, help="dashboard port")
    p.add_argument("--fault", action="append", default=[], metavar="DRONE:NAME@T", help="as for emulate")
    p.add_argument("--link-fault", action="append", default=[], metavar="KIND[:K=V,...][@T0[-T1]]",
                   help="radio_down:radio=N, loss:percent=P, burst:percent=P,mean_ms=M or forge:rate_hz=R, "
                        "over show time T0 to T1 (default all)")
    p.add_argument("--faults", metavar="FILE", help="faults file: [[drone]] and [[link]] tables")
    p.add_argument("--wind", type=float, default=0.0, metavar="SPEED",
                   help="constant wind over the whole fleet, m/s (direction from the seed; plus gusts)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--report", help="JSON report to write")
    p.add_argument("--max-lag-ms", type=float, default=1000.0, metavar="MS",
                   help="largest lag (simulated ms) of a drone behind the shared clock for the run to count "
                        "(default 1000)")
    p.set_defaults(handler=cmd_rehearse)

    p = sub.add_parser("preview", help="play a compiled show in the browser, no fleet")
    p.add_argument("show")
    p.add_argument("--port", type=int, default=8080)
    p.add_argument("--host", default="127.0.0.1")
    p.set_defaults(handler=cmd_preview)


def _check_host(host: str, port: int) -> None:
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(_WARNING.format(host=host, port=port), file=sys.stderr)


def cmd_gcs(args: argparse.Namespace) -> int:
    """`nightshow gcs --show FILE --keys DIR`."""
    import asyncio

    from choreography.showfile import read_show
    from link.clock import SystemClock
    from link.keys import load_master

    from .app import GroundStation

    show = read_show(args.show)
    master = load_master(args.keys)
    links = []
    for text in args.link or ["127.0.0.1:14550"]:
        host, _, port = text.rpartition(":")
        if not host or not port.isdigit():
            raise LinkError(f"--link {text!r}: expected HOST:PORT")
        links.append((host, int(port)))
    _check_host(args.host, args.port)
    gs = GroundStation(show, master, SystemClock(), links, args.host, args.port, args.log)

    async def main():
        await gs.start()
        print(f"dashboard on http://{args.host}:{args.port}; links on "
              + ", ".join(f"{h}:{p}" for h, p in gs.link_addrs), flush=True)
        await gs.run(asyncio.Event())

    asyncio.run(main())
    return 0


def _start_in(args) -> float:
    text = args.start_in.strip().lower().removesuffix("s")
    try:
        value = float(text)
    except ValueError:
        raise LinkError(f"--start-in {args.start_in!r}: expected seconds such as 30s") from None
    if value < 1:
        raise LinkError("--start-in must be at least 1 s")
    return value


def start_delay(start_at: str, now_utc_s: float, earliest_s: float = 5.0) -> float:
    """Seconds from now to the next `HH:MM[:SS]` UTC within 12 hours.

    Args:
        start_at: the `--start-at` text.
        now_utc_s: UTC now, s.
        earliest_s: shortest delay accepted, s.

    Raises:
        LinkError: malformed, out of range, in the past (by up to 12 h) or sooner than `earliest_s`.
    """
    parts = start_at.strip().split(":")
    try:
        if len(parts) not in (2, 3) or not all(p.isdigit() for p in parts):
            raise ValueError
        h, m, sec = int(parts[0]), int(parts[1]), int(parts[2]) if len(parts) == 3 else 0
        if not (h < 24 and m < 60 and sec < 60):
            raise ValueError
    except ValueError:
        raise LinkError(f"--start-at {start_at!r}: expected HH:MM or HH:MM:SS (UTC, 24-hour)") from None
    now = now_utc_s % 86400
    ahead = (h * 3600 + m * 60 + sec - now) % 86400
    clock = f"{int(now // 3600):02d}:{int(now % 3600 // 60):02d}:{int(now % 60):02d}"
    if ahead > 43200:
        raise LinkError(f"--start-at {start_at}: that is {(86400 - ahead) / 60:.0f} min in the past (UTC now {clock})")
    if ahead < earliest_s:
        raise LinkError(f"--start-at {start_at}: less than {earliest_s:g} s from now (UTC now {clock}); "
                        "the fleet needs time to start and pass its pre-flight checks")
    return ahead


def cmd_rehearse(args: argparse.Namespace) -> int:
    """`nightshow rehearse SOURCE [--start-in 30s | --start-at 19:20] [--speed K] [--headless] --report FILE`."""
    import time

    from link.air import parse_link_fault

    from .rehearse import RehearsalConfig, check_fault, load_faults, rehearse

    if args.speed <= 0:
        raise LinkError(f"--speed must be > 0, got {args.speed}")
    if not 0 <= args.wind < 30:
        raise LinkError(f"--wind must be a speed from 0 to 30 m/s, got {args.wind}")
    if not args.headless:
        _check_host("127.0.0.1", args.port)
        print(f"dashboard on http://127.0.0.1:{args.port}", flush=True)
    drone_faults = tuple(check_fault(f, f"--fault {f!r}") for f in args.fault)
    link_faults = tuple(parse_link_fault(f) for f in args.link_fault)
    if args.faults:
        more, more_links = load_faults(args.faults)
        drone_faults, link_faults = drone_faults + more, link_faults + more_links
    now = time.time()
    start_utc = now + start_delay(args.start_at, now) if args.start_at else None
    cfg = RehearsalConfig(speed=args.speed, start_in_s=_start_in(args), start_utc=start_utc,
                          headless=args.headless, http_port=args.port,
                          faults=drone_faults, link_faults=link_faults, seed=args.seed, wind_mps=args.wind,
                          max_lag_ms=args.max_lag_ms)
    status, report = rehearse(args.source, cfg, args.report)
    print(f"{'drone':>5} {'rms m':>7} {'max m':>7}  {'final state':<18} pad")
    for k, v in report["drones"].items():
        rms = f"{v['rms_error_m']:7.3f}" if v.get("rms_error_m") is not None else f"{'-':>7}"
        mx = f"{v['max_error_m']:7.3f}" if v.get("max_error_m") is not None else f"{'-':>7}"
        print(f"{k:>5} {rms} {mx}  {v['final_state']:<18} {'yes' if v['landed_on_pad'] else 'NO'}")
    spread = report["start_spread_ms"]
    print(f"path-start spread {spread:.2f} ms; emulation lag behind the clock at most "
          f"{report['max_lag_ms']:.0f} ms (simulated)" if spread is not None else "no path start recorded")
    if report["min_separation_flown_m"] is not None:
        pair, t = report["min_separation_flown_pair"], report.get("min_separation_flown_t")
        print(f"closest approach flown: {report['min_separation_flown_m']:.2f} m (drones {pair[0]} and {pair[1]}"
              + (f" at t={t:.1f} s" if t is not None else "") + f"; planned {report['min_separation_planned_m']:.2f} m, "
              f"safety.min_separation {report['min_separation_required_m']:g} m)")
    if report.get("clock_offset_error_ms") is not None:
        rtt = max(v["clock_sync_rtt_ms"] for v in report["drones"].values() if v.get("clock_sync_rtt_ms") is not None)
        print(f"clock sync: each drone's offset measured within {report['clock_offset_error_ms']:.2f} ms of its "
              f"error (round trips up to {rtt:.2f} ms, simulated)")
    if report.get("drone_cores"):
        print(f"drone processes: {report['step_cpu_ms']:.3f} ms of CPU per control step, "
              f"{report['drone_cores']:.2f} cores at {args.speed:g}x")
    for i, link in enumerate(report["link"]):
        down = link["downlink"]
        print(f"radio {i + 1}: to ground sent {link['sent']}, received {link['received']}, lost {link['lost']}, "
              f"duplicates {link['duplicates']}, rejected {sum(link['rejected'].values())}; to drones sent "
              f"{down['sent']}, received {down['received']}, lost {down['lost']}, "
              f"rejected {sum(down['rejected'].values())}")
    for i, air in enumerate(report.get("air", [])):
        forged = sum(air["forged"].values())
        print(f"air, radio {i + 1}: dropped {air['dropped_up']} up and {air['dropped_down']} down"
              + (f", forged {forged}" if forged else ""))
    if args.report:
        print(f"report: {args.report}")
    from .rehearse import WARN_LAG_MS

    if not report["kept_up"]:
        print(f"rehearsal: the emulation fell {report['max_lag_ms'] / 1000:.1f} s (simulated) behind the shared "
              f"clock: this machine cannot run {len(report['drones'])} drones at {args.speed:g}x; the fleet was not "
              "synchronous. Use a lower --speed.")
    elif (report["max_lag_ms"] or 0) > WARN_LAG_MS:
        at = f" at show time {report['max_lag_at_s']:.1f} s" if report.get("max_lag_at_s") is not None else ""
        print(f"rehearsal: warning: the emulation stalled up to {report['max_lag_ms']:.0f} ms (simulated) behind the "
              f"shared clock{at} (a busy machine)")
    print("rehearsal: " + ("every drone landed on its pad" if status == 0 else
                           "FAILED: " + ("; ".join(report["failures"]) or "interrupted")))
    return status


def cmd_preview(args: argparse.Namespace) -> int:
    """`nightshow preview FILE`."""
    import asyncio

    from choreography.showfile import read_show

    from .preview import Preview

    show = read_show(args.show)
    _check_host(args.host, args.port)
    pv = Preview(show, args.host, args.port)
    print(f"preview on http://{args.host}:{args.port}", flush=True)
    asyncio.run(pv.run(asyncio.Event()))
    return 0
